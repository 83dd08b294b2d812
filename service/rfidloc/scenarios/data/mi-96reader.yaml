# Mi & Takahashi's 96-reader system (Section 4.1 / 5.3): 96 small HF readers (30 mm
# antennas, l1 = 44.5 mm, l2 = 37.5 mm, a plus-shaped cross; core.hf.cross_layout_96) under
# an omnidirectional robot driving the square loop at 100 mm/s over 100 tags/m^2; h_a = 20 mm,
# h_c = 8 mm, R = 15 mm. Tags installed with 5 mm error, odometry with eq. 1's noise.
# One reader id with 96 antenna ports; one batch of 96 rounds every 50 ms.
# Generated once from core.hf.cross_layout_96.
name: mi-96reader
description: 'Mi & Takahashi: 96 small HF readers (cross), 100 tags/m^2 lattice, square loop at 0.1 m/s'
duration_s: 120
site:
  v: 1
  name: mi-96reader
  description: Mi & Takahashi 96-reader robot on a 3 m x 3 m floor-tag lattice
  readers:
  - id: mi96-hf
    band: hf
    robot: mi96
    antennas:
    - port: 1
      pose:
        x: -0.28925
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 2
      pose:
        x: -0.28925
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 3
      pose:
        x: -0.28925
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 4
      pose:
        x: -0.28925
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 5
      pose:
        x: -0.24475
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 6
      pose:
        x: -0.24475
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 7
      pose:
        x: -0.24475
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 8
      pose:
        x: -0.24475
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 9
      pose:
        x: -0.20025
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 10
      pose:
        x: -0.20025
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 11
      pose:
        x: -0.20025
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 12
      pose:
        x: -0.20025
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 13
      pose:
        x: -0.15575
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 14
      pose:
        x: -0.15575
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 15
      pose:
        x: -0.15575
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 16
      pose:
        x: -0.15575
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 17
      pose:
        x: -0.11125
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 18
      pose:
        x: -0.11125
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 19
      pose:
        x: -0.11125
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 20
      pose:
        x: -0.11125
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 21
      pose:
        x: -0.06675
        y: -0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 22
      pose:
        x: -0.06675
        y: -0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 23
      pose:
        x: -0.06675
        y: -0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 24
      pose:
        x: -0.06675
        y: -0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 25
      pose:
        x: -0.06675
        y: -0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 26
      pose:
        x: -0.06675
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 27
      pose:
        x: -0.06675
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 28
      pose:
        x: -0.06675
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 29
      pose:
        x: -0.06675
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 30
      pose:
        x: -0.06675
        y: 0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 31
      pose:
        x: -0.06675
        y: 0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 32
      pose:
        x: -0.06675
        y: 0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 33
      pose:
        x: -0.06675
        y: 0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 34
      pose:
        x: -0.06675
        y: 0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 35
      pose:
        x: -0.02225
        y: -0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 36
      pose:
        x: -0.02225
        y: -0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 37
      pose:
        x: -0.02225
        y: -0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 38
      pose:
        x: -0.02225
        y: -0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 39
      pose:
        x: -0.02225
        y: -0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 40
      pose:
        x: -0.02225
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 41
      pose:
        x: -0.02225
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 42
      pose:
        x: -0.02225
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 43
      pose:
        x: -0.02225
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 44
      pose:
        x: -0.02225
        y: 0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 45
      pose:
        x: -0.02225
        y: 0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 46
      pose:
        x: -0.02225
        y: 0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 47
      pose:
        x: -0.02225
        y: 0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 48
      pose:
        x: -0.02225
        y: 0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 49
      pose:
        x: 0.02225
        y: -0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 50
      pose:
        x: 0.02225
        y: -0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 51
      pose:
        x: 0.02225
        y: -0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 52
      pose:
        x: 0.02225
        y: -0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 53
      pose:
        x: 0.02225
        y: -0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 54
      pose:
        x: 0.02225
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 55
      pose:
        x: 0.02225
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 56
      pose:
        x: 0.02225
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 57
      pose:
        x: 0.02225
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 58
      pose:
        x: 0.02225
        y: 0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 59
      pose:
        x: 0.02225
        y: 0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 60
      pose:
        x: 0.02225
        y: 0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 61
      pose:
        x: 0.02225
        y: 0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 62
      pose:
        x: 0.02225
        y: 0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 63
      pose:
        x: 0.06675
        y: -0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 64
      pose:
        x: 0.06675
        y: -0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 65
      pose:
        x: 0.06675
        y: -0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 66
      pose:
        x: 0.06675
        y: -0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 67
      pose:
        x: 0.06675
        y: -0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 68
      pose:
        x: 0.06675
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 69
      pose:
        x: 0.06675
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 70
      pose:
        x: 0.06675
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 71
      pose:
        x: 0.06675
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 72
      pose:
        x: 0.06675
        y: 0.09375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 73
      pose:
        x: 0.06675
        y: 0.13125
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 74
      pose:
        x: 0.06675
        y: 0.16875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 75
      pose:
        x: 0.06675
        y: 0.20625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 76
      pose:
        x: 0.06675
        y: 0.24375
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 77
      pose:
        x: 0.11125
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 78
      pose:
        x: 0.11125
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 79
      pose:
        x: 0.11125
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 80
      pose:
        x: 0.11125
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 81
      pose:
        x: 0.15575
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 82
      pose:
        x: 0.15575
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 83
      pose:
        x: 0.15575
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 84
      pose:
        x: 0.15575
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 85
      pose:
        x: 0.20025
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 86
      pose:
        x: 0.20025
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 87
      pose:
        x: 0.20025
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 88
      pose:
        x: 0.20025
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 89
      pose:
        x: 0.24475
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 90
      pose:
        x: 0.24475
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 91
      pose:
        x: 0.24475
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 92
      pose:
        x: 0.24475
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 93
      pose:
        x: 0.28925
        y: -0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 94
      pose:
        x: 0.28925
        y: -0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 95
      pose:
        x: 0.28925
        y: 0.01875
        z: 0.02
      detection_sphere_radius_m: 0.015
    - port: 96
      pose:
        x: 0.28925
        y: 0.05625
        z: 0.02
      detection_sphere_radius_m: 0.015
  robots:
  - id: mi96
    floor_map: floor
    hf_period_s: 0.05
    estimators:
    - kind: hf_mcl
      params:
        motion_sigma:
        - 0.02
        - 0.02
        - 0.05
        detection_centre_depth_m: 0.008
  floor_maps:
  - id: floor
    lattice:
      nx: 31
      ny: 31
      density_per_m2: 100
      epc_prefix: F100
world:
  robots:
  - id: mi96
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
      loop: true
    odometry:
      trans_std_per_s: 0.02
      rot_std_per_s: 0.05
  hf:
    centre_depth_m: 0.008
    install_jitter_m: 0.005
