# Minimal map_match site (Saab & Msheik): one fixed antenna at 1 m height looking along +x,
# one object with three tags (tag 1 is the pivot), localised from their RSSI.
# Every field: docs/site-format.md.
name: dock
description: one tagged object in front of a fixed antenna
readers:
  - id: dock0
    band: uhf
    antennas:
      - {port: 1, pose: {x: 0.0, y: 0.0, z: 1.0, theta: 0.0}}
objects:
  - id: pallet
    tags:
      - {epc: "A0A00001", x: 0.0, y: 0.0}
      - {epc: "A0A00002", x: 0.6, y: 0.0}
      - {epc: "A0A00003", x: 0.0, y: 0.6}
    observed_by: {reader: dock0, antenna: 1}
    # log-distance model: RSSI at d0 and the path-loss exponent q (Saab eq. 4)
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
