# The AdaRF recordings (dataset 1): one Impinj reader antenna on a carriage that moves along
# a straight track and stops at aperture points 0.02 m apart; five tags on a line parallel
# to the track, 0.20 m apart, on the side the antenna faces.
#
# Frame: x along the track, y towards the tag line, the antenna on y = 0. The carriage is
# the robot `track`, moving along its own x axis; the antenna sits on it facing +y (the
# recordings do not state the boresight: facing the tag line is the assumption). Tags and
# antenna are taken as coplanar. The reader hops over 8 channels, 920.625 to 924.125 MHz in
# 0.5 MHz steps; transmit power, antenna and tag models are not stated. No RF model is
# given here: `rfidloc calibrate` fits one (rssi_model, tag_offsets_db) from the reads.
#
# The tags are located from their phase along the track (phase_track: per-channel offsets
# profiled out, channels combined; tags in front of the antenna, the +y side). The RSSI
# particle filter uhf_tag_pf runs on the same robot in adarf-uhf-tag-pf.yaml (both publish
# track/tags/EPC, so a robot runs one of them).
#
# rigid_bodies states the layout the dataset describes: the five tags on one strip parallel
# to the track, 0.20 m apart in EPC order (offsets from the middle tag, along the track).
# The default ignores it; the `rigid` variant (variant: rigid) locates the five jointly.
v: 1
name: adarf
description: >-
  AdaRF: one Impinj antenna (port 1) on a carriage moving along a straight track (robot
  'track', along its own x axis), facing the tag line (assumed); five tags on a line
  parallel to the track, 0.20 m apart; 8 channels, 920.625-924.125 MHz.
readers:
  - id: impinj
    band: uhf
    robot: track
    frequency_mhz: 922.375  # the middle of the 8-channel hop plan
    antennas:
      - {port: 1, pose: {x: 0.0, y: 0.0, z: 0.0, theta: 1.5707963267948966}}
robots:
  - id: track
    tracked_tags:
      - "100000000000000000000000"
      - "100000000000000000000001"
      - "100000000000000000000002"
      - "100000000000000000000003"
      - "100000000000000000000004"
    estimators:
      - kind: phase_track
        params:
          rigid_bodies:
            - "100000000000000000000000": [-0.4, 0.0]
              "100000000000000000000001": [-0.2, 0.0]
              "100000000000000000000002": [0.0, 0.0]
              "100000000000000000000003": [0.2, 0.0]
              "100000000000000000000004": [0.4, 0.0]
