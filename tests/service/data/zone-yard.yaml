# The zone and event tests' site: three three-tag crates, each in front of its own fixed
# antenna (power-map matching of noiseless RSSI: a tight validity set, converged poses),
# 10 m apart along y, and zones: the bay beyond x = 2.2 m in front of gate-a, the dock
# (dwell and exit delay) in front of gate-b. Crate c's antenna has no zone.
v: 1
name: zyard
readers:
  - id: gate-a
    antennas: [{port: 1, pose: {x: 0.0, y: 0.0, z: 1.0}}]
  - id: gate-b
    antennas: [{port: 1, pose: {x: 0.0, y: 10.0, z: 1.0}}]
  - id: gate-c
    antennas: [{port: 1, pose: {x: 0.0, y: 20.0, z: 1.0}}]
objects:
  - id: crate-a
    tags:
      - {epc: "C0A0001", x: 0.0, y: 0.0}
      - {epc: "C0A0002", x: 0.6, y: 0.0}
      - {epc: "C0A0003", x: 0.0, y: 0.6}
    observed_by: {reader: gate-a, antenna: 1}
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
    estimator: {kind: map_match, variant: tight}
  - id: crate-b
    tags:
      - {epc: "C0B0001", x: 0.0, y: 0.0}
      - {epc: "C0B0002", x: 0.6, y: 0.0}
      - {epc: "C0B0003", x: 0.0, y: 0.6}
    observed_by: {reader: gate-b, antenna: 1}
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
    estimator: {kind: map_match, variant: tight}
  - id: crate-c
    tags:
      - {epc: "C0C0001", x: 0.0, y: 0.0}
      - {epc: "C0C0002", x: 0.6, y: 0.0}
      - {epc: "C0C0003", x: 0.0, y: 0.6}
    observed_by: {reader: gate-c, antenna: 1}
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
    estimator: {kind: map_match, variant: tight}
variants:
  - name: tight
    kind: map_match
    params: {q_levels: 48, sigma_db: 0.1, delta_p_db: 0.1, lost_after_invalid: 3}
zones:
  - id: bay
    name: Bay
    kind: area
    geometry:
      type: Polygon
      coordinates: [[[2.2, -3.0], [6.0, -3.0], [6.0, 3.0], [2.2, 3.0], [2.2, -3.0]]]
  - id: dock
    name: Dock door
    kind: dock_door
    dwell_s: 1.0
    exit_delay_s: 0.6
    geometry:
      type: MultiPolygon
      coordinates:
        - [[[2.2, 7.0], [6.0, 7.0], [6.0, 13.0], [2.2, 13.0], [2.2, 7.0]]]
