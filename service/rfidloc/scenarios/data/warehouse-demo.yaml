# The live demo (`make demo`): all three estimators at once on one site.
# - agv-a, agv-b: omnidirectional robots with 8 HF readers each (Mi & Takahashi) on a
#   3 m x 3 m floor lattice of 100 tags/m^2 (tags installed with 5 mm error).
# - scout: a robot with 6 UHF antennas sweeping 9 power levels every 100 ms (Deyle et al.)
#   tracking four shelf tags; motion noise per 40 mm step scaled from the paper's 0.2 m step.
# - pallet-a, pallet-b, cart-c: three-tag objects (80 cm) in front of the dock antenna at
#   (16, 0) looking along +y (Saab & Msheik); 12 rounds/s of 9 tags, about 100 reads/s;
#   pallet-a is moved at t = 45 s.
# Generated once by a short script; edit freely.
name: warehouse-demo
description: 'All three kinds: 2 HF-MCL robots on a floor-tag lattice, a UHF robot tracking 4 tags, 3
  tagged objects at a dock antenna'
duration_s: 3600
site:
  v: 1
  name: warehouse
  description: 'warehouse-demo: two HF floor-tag robots, a UHF tag-tracking robot, three tagged objects
    at a dock antenna'
  readers:
  - id: hf-a-readers
    band: hf
    robot: agv-a
    antennas:
    - port: 1
      pose:
        x: 0.1
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 2
      pose:
        x: 0.2
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 3
      pose:
        x: -0.1
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 4
      pose:
        x: -0.2
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 5
      pose:
        x: 0
        y: 0.1
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 6
      pose:
        x: 0
        y: 0.2
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 7
      pose:
        x: 0
        y: -0.1
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 8
      pose:
        x: 0
        y: -0.2
        z: 0.024
      detection_sphere_radius_m: 0.03
  - id: hf-b-readers
    band: hf
    robot: agv-b
    antennas:
    - port: 1
      pose:
        x: 0.1
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 2
      pose:
        x: 0.2
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 3
      pose:
        x: -0.1
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 4
      pose:
        x: -0.2
        y: 0
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 5
      pose:
        x: 0
        y: 0.1
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 6
      pose:
        x: 0
        y: 0.2
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 7
      pose:
        x: 0
        y: -0.1
        z: 0.024
      detection_sphere_radius_m: 0.03
    - port: 8
      pose:
        x: 0
        y: -0.2
        z: 0.024
      detection_sphere_radius_m: 0.03
  - id: uhf-c-reader
    band: uhf
    robot: scout
    cable_loss_db: -2.5
    power_levels_dbm:
    - 5.0
    - 8.125
    - 11.25
    - 14.375
    - 17.5
    - 20.625
    - 23.75
    - 26.875
    - 30.0
    antennas:
    - port: 1
      pose:
        theta: 0.0
        z: 1.0
    - port: 2
      pose:
        theta: 1.047197551197
        z: 1.0
    - port: 3
      pose:
        theta: 2.094395102393
        z: 1.0
    - port: 4
      pose:
        theta: 3.14159265359
        z: 1.0
    - port: 5
      pose:
        theta: 4.188790204786
        z: 1.0
    - port: 6
      pose:
        theta: 5.235987755983
        z: 1.0
  - id: dock-reader
    band: uhf
    antennas:
    - port: 1
      pose:
        x: 16.0
        y: 0.0
        theta: 1.570796326795
  robots:
  - id: agv-a
    floor_map: floor
    hf_period_s: 0.05
    estimators:
    - kind: hf_mcl
      params:
        motion_sigma:
        - 0.02
        - 0.02
        - 0.05
        detection_centre_depth_m: 0.024
  - id: agv-b
    floor_map: floor
    hf_period_s: 0.05
    estimators:
    - kind: hf_mcl
      params:
        motion_sigma:
        - 0.02
        - 0.02
        - 0.05
        detection_centre_depth_m: 0.024
  - id: scout
    tracked_tags:
    - AA01
    - AA02
    - AA03
    - AA04
    estimators:
    - kind: uhf_tag_pf
      params:
        tag_height_m: 1.0
        ceiling_height_m: 2.85
        motion_trans_std_abs_m: 0.004
        motion_rot_std_abs_rad: 0.004
  objects:
  - id: pallet-a
    tags:
    - epc: 0B000
      x: 0.0
      y: 0.0
    - epc: 0B001
      x: 0.8
      y: 0.0
    - epc: 0B002
      x: 0.0
      y: 0.8
    observed_by:
      reader: dock-reader
      antenna: 1
  - id: pallet-b
    tags:
    - epc: 0B100
      x: 0.0
      y: 0.0
    - epc: 0B101
      x: 0.8
      y: 0.0
    - epc: 0B102
      x: 0.0
      y: 0.8
    observed_by:
      reader: dock-reader
      antenna: 1
  - id: cart-c
    tags:
    - epc: 0B200
      x: 0.0
      y: 0.0
    - epc: 0B201
      x: 0.8
      y: 0.0
    - epc: 0B202
      x: 0.0
      y: 0.8
    observed_by:
      reader: dock-reader
      antenna: 1
  floor_maps:
  - id: floor
    lattice:
      nx: 31
      ny: 31
      density_per_m2: 100
      epc_prefix: F100
world:
  robots:
  - id: agv-a
    step_s: 0.05
    route:
      waypoints:
      - - 0.83
        - 0.79
      - - 2.21
        - 0.79
      - - 2.21
        - 2.17
      - - 0.83
        - 2.17
      speed_m_s: 0.1
      turn_rate_rad_s: 0.5
    odometry:
      trans_std_per_s: 0.02
      rot_std_per_s: 0.05
  - id: agv-b
    step_s: 0.05
    route:
      waypoints:
      - - 0.45
        - 2.55
      - - 0.45
        - 1.35
      - - 1.65
        - 1.35
      speed_m_s: 0.15
      turn_rate_rad_s: 0.5
    odometry:
      trans_std_per_s: 0.02
      rot_std_per_s: 0.05
  - id: scout
    step_s: 0.1
    uhf_sweep_period_s: 0.1
    route:
      waypoints:
      - - 6.0
        - 0.5
      - - 12.5
        - 0.5
      - - 12.5
        - 7.0
      - - 6.0
        - 7.0
      speed_m_s: 0.4
      turn_rate_rad_s: 0.8
    odometry:
      trans_std_frac: 0.05
      rot_std_frac: 0.05
      rot_std_per_s: 0.02
  objects:
  - id: pallet-a
    placements:
    - t_s: 0.0
      x: 15.2
      y: 1.6
      theta: 0.0
    - t_s: 45.0
      x: 15.6
      y: 2.4
      theta: 1.570796
  - id: pallet-b
    placements:
    - t_s: 0.0
      x: 16.4
      y: 1.2
      theta: 1.570796
  - id: cart-c
    placements:
    - t_s: 0.0
      x: 16.6
      y: 2.6
      theta: 3.141593
  uhf_tags:
  - epc: AA01
    x: 7.0
    y: 4.0
    z: 1.0
  - epc: AA02
    x: 10.5
    y: 6.5
    z: 1.0
  - epc: AA03
    x: 12.0
    y: 2.0
    z: 1.0
  - epc: AA04
    x: 8.5
    y: 1.0
    z: 1.0
  hf:
    centre_depth_m: 0.024
    install_jitter_m: 0.005
  fixed:
    sigma_db: 1.0
    delta_p_db: 1.0
    read_rate_hz: 12.0
    true_path_loss:
      p_r_d0_dbm: -40.0
      d0_m: 1.0
      q: 2.0
      angle_loss:
        kind: piecewise
        flat_half_width_deg: 28.0
        coeff_db_per_deg2: 0.0024
