# adarf-map-match.yaml with the map matcher's `missing_tags` variant: a reading is matched on
# the tags read in it (those with a read in the 100-round averaging window), the unread tags'
# terms left out of eq. 14, so an object with a tag that is never read is still posed (from
# at least 2 read tags; `converged` only from at least 3). With every tag read it is the
# faithful matcher. Everything else as in adarf-map-match.yaml: the antenna parked at
# x = 0.50 m facing +y (assumed), the five tags 0.20 m apart as one object, pivot the middle
# tag 100...02; `rfidloc calibrate --out` fits the RF model into a copy.
v: 1
name: adarf-map-match-missing-tags
description: >-
  AdaRF from one aperture: one fixed Impinj antenna at x = 0.50 m facing +y (assumed); the
  five-tag line (0.20 m spacing) as one object, pivot the middle tag; map_match from RSSI
  over the tags read (variant missing_tags).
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
    estimator: {kind: map_match, variant: missing_tags, params: {d_min_m: 0.3, averaging_window: 100}}
