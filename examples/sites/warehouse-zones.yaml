# The warehouse demo's site (the same site id, so `rfidloc emulate warehouse-demo` feeds it)
# with zones: agv-a's square route crosses aisle-east, agv-b's route crosses shelf-west, and
# the three pallets stand in dock-1 (pallet-a is moved at t = 45 s). The scout has no world
# pose (its tags are estimated in its frame), so it is in no zone.
# Serve it: rfidloc serve --site examples/sites/warehouse-zones.yaml
# Zones and events: docs/zones.md; every field: docs/site-format.md.
name: warehouse
description: 'warehouse-demo: two HF floor-tag robots, a UHF tag-tracking robot, three tagged objects
  at a dock antenna'
readers:
- id: hf-a-readers
  band: hf
  robot: agv-a
  antennas:
  - port: 1
    pose: {x: 0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 2
    pose: {x: 0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 3
    pose: {x: -0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 4
    pose: {x: -0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 5
    pose: {y: 0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 6
    pose: {y: 0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 7
    pose: {y: -0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 8
    pose: {y: -0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
- id: hf-b-readers
  band: hf
  robot: agv-b
  antennas:
  - port: 1
    pose: {x: 0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 2
    pose: {x: 0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 3
    pose: {x: -0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 4
    pose: {x: -0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 5
    pose: {y: 0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 6
    pose: {y: 0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 7
    pose: {y: -0.1, z: 0.024}
    detection_sphere_radius_m: 0.03
  - port: 8
    pose: {y: -0.2, z: 0.024}
    detection_sphere_radius_m: 0.03
- id: uhf-c-reader
  robot: scout
  cable_loss_db: -2.5
  power_levels_dbm: [5.0, 8.125, 11.25, 14.375, 17.5, 20.625, 23.75, 26.875, 30.0]
  antennas:
  - port: 1
    pose: {z: 1.0}
  - port: 2
    pose: {z: 1.0, theta: 1.047197551197}
  - port: 3
    pose: {z: 1.0, theta: 2.094395102393}
  - port: 4
    pose: {z: 1.0, theta: 3.14159265359}
  - port: 5
    pose: {z: 1.0, theta: 4.188790204786}
  - port: 6
    pose: {z: 1.0, theta: 5.235987755983}
- id: dock-reader
  antennas:
  - port: 1
    pose: {x: 16.0, theta: 1.570796326795}
robots:
- id: agv-a
  floor_map: floor
  estimators:
  - kind: hf_mcl
    params:
      motion_sigma: [0.02, 0.02, 0.05]
      detection_centre_depth_m: 0.024
- id: agv-b
  floor_map: floor
  estimators:
  - kind: hf_mcl
    params:
      motion_sigma: [0.02, 0.02, 0.05]
      detection_centre_depth_m: 0.024
- id: scout
  estimators:
  - kind: uhf_tag_pf
    params: {tag_height_m: 1.0, ceiling_height_m: 2.85, motion_trans_std_abs_m: 0.004, motion_rot_std_abs_rad: 0.004}
  tracked_tags: [AA01, AA02, AA03, AA04]
objects:
- id: pallet-a
  tags:
  - {epc: 0B000, x: 0.0, y: 0.0}
  - {epc: 0B001, x: 0.8, y: 0.0}
  - {epc: 0B002, x: 0.0, y: 0.8}
  observed_by: {reader: dock-reader, antenna: 1}
- id: pallet-b
  tags:
  - {epc: 0B100, x: 0.0, y: 0.0}
  - {epc: 0B101, x: 0.8, y: 0.0}
  - {epc: 0B102, x: 0.0, y: 0.8}
  observed_by: {reader: dock-reader, antenna: 1}
- id: cart-c
  tags:
  - {epc: 0B200, x: 0.0, y: 0.0}
  - {epc: 0B201, x: 0.8, y: 0.0}
  - {epc: 0B202, x: 0.0, y: 0.8}
  observed_by: {reader: dock-reader, antenna: 1}
floor_maps:
- id: floor
  lattice: {nx: 31, ny: 31, density_per_m2: 100.0, epc_prefix: F100}
zones:
- id: aisle-east
  name: East aisle
  kind: area
  geometry:
    type: Polygon
    coordinates: [[[1.9, 0.4], [2.6, 0.4], [2.6, 2.6], [1.9, 2.6], [1.9, 0.4]]]
  exit_delay_s: 1.0
- id: shelf-west
  name: West shelf
  kind: shelf
  geometry:
    type: Polygon
    coordinates: [[[0.15, 1.6], [0.75, 1.6], [0.75, 2.2], [0.15, 2.2], [0.15, 1.6]]]
  exit_delay_s: 1.0
- id: dock-1
  name: Dock door 1
  kind: dock_door
  geometry:
    type: Polygon
    coordinates: [[[14.4, 0.4], [17.6, 0.4], [17.6, 3.6], [14.4, 3.6], [14.4, 0.4]]]
  dwell_s: 30.0
