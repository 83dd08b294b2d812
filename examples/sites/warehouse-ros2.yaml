# The warehouse demo's site (the same name, so `rfidloc emulate warehouse-demo` feeds it) with
# every robot and object published to ROS 2 in rmw_zenoh's form, domain 0 (docs/ros2.md).
# Serve it: rfidloc serve --site examples/sites/warehouse-ros2.yaml
# A test checks that, less its ros2 block, it equals examples/sites/warehouse.yaml.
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

ros2:
  wire: rmw_zenoh
  domain_id: 0
  distro: jazzy
  map_frame: map
  entities:
  - {id: agv-a}              # ROS name agv_a: /agv_a/pose, /agv_a/initialpose
  - {id: agv-b}
  - {id: scout, frame: scout/base_link}  # its UHF tags: /scout/tags/tag_<EPC>/pose
  - {id: pallet-a}
  - {id: pallet-b}
  - {id: cart-c}
