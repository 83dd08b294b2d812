# Site for the client, dashboard and deployment tests: two objects in front of one fixed
# antenna (power-map matching) and an HF robot over a floor lattice (MCL, for particles).
v: 1
name: yard
description: client and dashboard test site
readers:
  - id: gate
    band: uhf
    antennas:
      - {port: 1, pose: {x: 0.0, y: 0.0, z: 1.0, theta: 0.0}}
  - id: hf0
    band: hf
    robot: bot
    antennas:
      - {port: 1, pose: {x: 0.1, y: 0.1}}
      - {port: 2, pose: {x: -0.1, y: -0.1}}
robots:
  - id: bot
    floor_map: floor
    estimators:
      - kind: hf_mcl
        params:
          filter: {min_particles: 200, max_particles: 200}
          reader_height_m: 0.024
          detection_centre_depth_m: 0.024
          detection_radius_m: 0.03
floor_maps:
  - id: floor
    lattice: {origin_x: 0.5, origin_y: -1.0, nx: 11, ny: 11, spacing_m: 0.2}
objects:
  - id: crate
    tags:
      - {epc: "C0C0001", x: 0.0, y: 0.0}
      - {epc: "C0C0002", x: 0.6, y: 0.0}
      - {epc: "C0C0003", x: 0.0, y: 0.6}
    observed_by: {reader: gate, antenna: 1}
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
    estimator:
      kind: map_match
      params: {q_levels: 24, lost_after_invalid: 3}
  - id: pallet
    tags:
      - {epc: "D0D0001", x: 0.0, y: 0.0}
      - {epc: "D0D0002", x: 0.5, y: 0.0}
      - {epc: "D0D0003", x: 0.0, y: 0.5}
    observed_by: {reader: gate, antenna: 1}
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
    estimator:
      kind: map_match
      params: {q_levels: 24, lost_after_invalid: 3}
