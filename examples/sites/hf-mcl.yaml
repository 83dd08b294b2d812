# Minimal hf_mcl site (Mi & Takahashi): one robot with two HF reader antennas under it,
# localised over a square lattice of floor tags. Every field: docs/site-format.md.
name: hf-floor
description: one robot over a floor-tag lattice (HF multi-reader MCL)
readers:
  - id: hf0
    band: hf
    robot: cart
    antennas:
      - {port: 1, pose: {x: 0.1, y: 0.0, z: 0.024}}
      - {port: 2, pose: {x: -0.1, y: 0.0, z: 0.024}}
robots:
  - id: cart
    floor_map: hall
    estimators:
      - kind: hf_mcl
floor_maps:
  - id: hall
    # 20 x 20 tags, 0.1 m apart, EPCs F1000000, F1000001, ... (row-major)
    lattice: {origin_x: 0.0, origin_y: 0.0, nx: 20, ny: 20, spacing_m: 0.1}
