# The service test site (a copy of tests/service/data/lab.yaml, so the reliability tests do
# not change when that one does): one UHF+HF robot over a floor lattice, one fixed reader.
v: 1
name: lab
description: service test site
readers:
  - id: uhf0
    band: uhf
    robot: r1
    power_levels_dbm: [15.0, 30.0]
    antennas:
      - {port: 1, pose: {theta: 0.0, z: 1.0}}
      - {port: 2, pose: {theta: 3.14159, z: 1.0}}
  - id: hf0
    band: hf
    robot: r1
    antennas:
      - {port: 1, pose: {x: 0.1, y: 0.1}}
      - {port: 2, pose: {x: -0.1, y: -0.1}}
  - id: fix0
    band: uhf
    antennas:
      - {port: 1, pose: {x: 0.0, y: 0.0, theta: 0.0, z: 1.0}}
robots:
  - id: r1
    floor_map: floor
    estimators:
      - kind: hf_mcl
        params:
          filter: {min_particles: 200, max_particles: 200}
          reader_height_m: 0.024
          detection_centre_depth_m: 0.024
          detection_radius_m: 0.03
      - kind: uhf_tag_pf
        params:
          particles: {min_particles: 200, max_particles: 200}
floor_maps:
  - id: floor
    lattice: {nx: 11, ny: 11, spacing_m: 0.1}
objects:
  - id: box
    tags:
      - {epc: "B0B0001", x: 0.0, y: 0.0}
      - {epc: "B0B0002", x: 0.8, y: 0.0}
      - {epc: "B0B0003", x: 0.0, y: 0.8}
    observed_by: {reader: fix0, antenna: 1}
    path_loss: {p_r_d0_dbm: -40.0, d0_m: 1.0, q: 2.0}
    estimator:
      kind: map_match
      params: {q_levels: 24}
