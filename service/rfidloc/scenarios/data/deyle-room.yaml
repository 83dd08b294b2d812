# Deyle, Kemp & Reynolds' apparatus: a robot with six UHF patch antennas (60 degrees apart)
# sweeping nine transmit power levels (5-30 dBm) drives through a 10 m x 12 m room with a
# 2.85 m ceiling; one particle filter per tag estimates the tag's range and bearing. The
# true world departs from the filter's model exactly as in the reproduction (threshold
# spread, shadowing, pattern ripple, gain and pointing errors, 2 dB reflection loss).
name: deyle-room
description: "Deyle et al.: 6 antennas x 9 power levels, 6 tags in a 10 m x 12 m room"
duration_s: 120
site:
  v: 1
  name: deyle-room
  description: Deyle UHF tag range/bearing robot in a 10 m x 12 m room
  readers:
    - id: deyle-uhf
      band: uhf
      robot: deyle
      cable_loss_db: -2.5
      power_levels_dbm: [5.0, 8.125, 11.25, 14.375, 17.5, 20.625, 23.75, 26.875, 30.0]
      antennas:
        - {port: 1, pose: {theta: 0.0, z: 1.0}}
        - {port: 2, pose: {theta: 1.0471975511965976, z: 1.0}}
        - {port: 3, pose: {theta: 2.0943951023931953, z: 1.0}}
        - {port: 4, pose: {theta: 3.141592653589793, z: 1.0}}
        - {port: 5, pose: {theta: 4.1887902047863905, z: 1.0}}
        - {port: 6, pose: {theta: 5.235987755982989, z: 1.0}}
  robots:
    - id: deyle
      tracked_tags: ["DE01", "DE02", "DE03", "DE04", "DE05", "DE06"]
      estimators:
        - kind: uhf_tag_pf
          params:
            tag_height_m: 1.0
            ceiling_height_m: 2.85
            motion_trans_std_abs_m: 0.004
            motion_rot_std_abs_rad: 0.004
world:
  robots:
    - id: deyle
      step_s: 0.1
      uhf_sweep_period_s: 0.1
      route:
        waypoints: [[2.0, 1.0], [2.0, 9.0], [8.0, 9.0], [8.0, 3.0]]
        speed_m_s: 0.4
        turn_rate_rad_s: 0.8
        loop: true
      odometry: {trans_std_frac: 0.05, rot_std_frac: 0.05, rot_std_per_s: 0.02}
  uhf_tags:
    - {epc: "DE01", x: 4.0, y: 6.0, z: 1.0}
    - {epc: "DE02", x: 6.5, y: 9.5, z: 1.0}
    - {epc: "DE03", x: 0.5, y: 11.0, z: 1.0}
    - {epc: "DE04", x: 9.0, y: 1.0, z: 1.0}
    - {epc: "DE05", x: 5.0, y: 11.5, z: 1.0}
    - {epc: "DE06", x: 6.0, y: 4.5, z: 1.0}
  uhf:
    ceiling_m: 2.85
    threshold_spread_db: 1.5
    shadowing_db: 2.0
    pattern_ripple_db: 1.0
    antenna_gain_offset_db: 0.5
    pointing_error_deg: 3.0
    reflection_loss_db: 2.0
