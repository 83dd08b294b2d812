# The AdaRF recordings (dataset 1) seen from ONE aperture: the antenna parked at x = 0.50 m
# on its track (file 24.csv of an experiment), facing the tag line (+y, assumed); the five
# tags, 0.20 m apart on a line parallel to the track, are one rigid object whose pose
# map_match finds from their RSSI alone (Saab & Msheik). The pivot (the object's origin,
# first tag) is the middle tag 100...02, so the pose is the object's centre.
#
# No RF model is given: the matcher's default log-distance model applies until
# `rfidloc calibrate` fits the reader's rssi_model (and tag_offsets_db) into a copy (--out).
# The search starts at 0.30 m (the tag lines lie 0.45-0.90 m from the track), nearer than
# the default far-field start of 0.5 m. One round holds one read (one CSV row), so the
# matcher averages each tag's RSSI over the last 100 rounds (Saab's Remark 1; about 20
# reads of each tag, across the hop channels).
v: 1
name: adarf-map-match
description: >-
  AdaRF from one aperture: one fixed Impinj antenna at x = 0.50 m facing +y (assumed); the
  five-tag line (0.20 m spacing) as one object, pivot the middle tag; map_match from RSSI.
readers:
  - id: impinj
    band: uhf
    frequency_mhz: 922.375  # the middle of the 8-channel hop plan
    antennas:
      - {port: 1, pose: {x: 0.5, y: 0.0, z: 0.0, theta: 1.5707963267948966}}
objects:
  - id: tagline
    tags:
      - {epc: "100000000000000000000002", x: 0.0, y: 0.0}
      - {epc: "100000000000000000000000", x: -0.4, y: 0.0}
      - {epc: "100000000000000000000001", x: -0.2, y: 0.0}
      - {epc: "100000000000000000000003", x: 0.2, y: 0.0}
      - {epc: "100000000000000000000004", x: 0.4, y: 0.0}
    observed_by: {reader: impinj, antenna: 1}
    estimator: {kind: map_match, params: {d_min_m: 0.3, averaging_window: 100}}
