# Minimal uhf_tag_pf site (Deyle, Kemp & Reynolds): a robot whose UHF reader sweeps two
# antennas over three transmit powers; every tag it reads gets a range/bearing filter in
# the robot frame. Every field: docs/site-format.md.
name: uhf-robot
description: one robot tracking the UHF tags around it
readers:
  - id: uhf0
    band: uhf
    robot: scout
    power_levels_dbm: [15.0, 22.5, 30.0]
    antennas:
      - {port: 1, pose: {z: 1.0, theta: 0.7854}}    # forward-left
      - {port: 2, pose: {z: 1.0, theta: -0.7854}}   # forward-right
robots:
  - id: scout
    estimators:
      - kind: uhf_tag_pf
    tracked_tags: []      # empty: every EPC the robot reads, up to max_tracked_tags
