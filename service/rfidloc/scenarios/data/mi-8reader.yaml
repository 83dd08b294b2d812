# Mi & Takahashi's 8-reader system (Section 4.2 / 5.4 / 6): an omnidirectional robot with
# eight HF readers in a cross (100 mm interval) drives a square loop at 100 mm/s over a
# 3 m x 3 m floor-tag lattice of 100 tags/m^2. The world differs from the map: tags are
# installed with 5 mm error (Section 6) and the odometry has eq. 1's noise.
name: mi-8reader
description: "Mi & Takahashi: 8 HF readers, 100 tags/m^2 lattice, square loop at 0.1 m/s"
duration_s: 120
site:
  v: 1
  name: mi-8reader
  description: Mi & Takahashi 8-reader robot on a 3 m x 3 m floor-tag lattice
  readers:
    - id: mi-hf
      band: hf
      robot: mi
      antennas:
        - {port: 1, pose: {x: 0.1, y: 0.0, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 2, pose: {x: 0.2, y: 0.0, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 3, pose: {x: -0.1, y: 0.0, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 4, pose: {x: -0.2, y: 0.0, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 5, pose: {x: 0.0, y: 0.1, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 6, pose: {x: 0.0, y: 0.2, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 7, pose: {x: 0.0, y: -0.1, z: 0.024}, detection_sphere_radius_m: 0.03}
        - {port: 8, pose: {x: 0.0, y: -0.2, z: 0.024}, detection_sphere_radius_m: 0.03}
  robots:
    - id: mi
      floor_map: floor
      hf_period_s: 0.05
      estimators:
        - kind: hf_mcl
          params:
            motion_sigma: [0.02, 0.02, 0.05]
            detection_centre_depth_m: 0.024
  floor_maps:
    - id: floor
      lattice: {nx: 31, ny: 31, density_per_m2: 100, epc_prefix: "F100"}
world:
  robots:
    - id: mi
      step_s: 0.05
      route:
        waypoints: [[0.83, 0.79], [2.21, 0.79], [2.21, 2.17], [0.83, 2.17]]
        speed_m_s: 0.1
        turn_rate_rad_s: 0.5
        loop: true
      odometry: {trans_std_per_s: 0.02, rot_std_per_s: 0.05}
  hf:
    centre_depth_m: 0.024
    install_jitter_m: 0.005
