# The RFID-Locate static tests: an Impinj Speedway R420 with four antennas standing on the
# ground at the corners of a 7 ft x 7 ft square, (0, 0) at the bottom-left corner
# (metres here: 7 ft = 2.1336 m). Port 1 at (0, 7) ft, port 2 at (7, 7), port 3 at (7, 0),
# port 4 at (0, 0). Antennas: port 1 S9028PCLJ (LHCP), port 2 S8658PL (RHCP, an 865-868 MHz
# model run in the 902-928 MHz band), port 3 S9028PCRJ (RHCP), port 4 S9028PCLJ (LHCP);
# the tags are linearly polarised. Where the antennas point is not recorded: each is taken
# as aimed horizontally at the square's centre. The reader hops over the 50 FCC channels,
# 902.75 to 927.25 MHz in 0.5 MHz steps; transmit power is not logged.
#
# Another test of the same layout (other grid points, fewer antennas reading, another tag
# height) takes this site as it is; a test whose antennas stand elsewhere (a larger square,
# the ports at other corners) needs a site of its own, and `rfidloc replay` / `calibrate`
# note when the truth places an antenna away from its port here.
#
# A one-antenna distance test uses port 1 alone: its truth places the tag that far along
# port 1's boresight, so the same site serves it. No RF model is given here: `rfidloc
# calibrate` fits one (rssi_model, the antennas' gain_offset_db) from the reads.
v: 1
name: rfid-locate
description: >-
  RFID-Locate: Impinj Speedway R420, four antennas on the ground at the corners of a
  7 ft x 7 ft square, each aimed at the centre (assumed); 50 FCC channels, 902.75-927.25 MHz.
readers:
  - id: r420
    band: uhf
    frequency_mhz: 915.0  # the middle of the FCC hop plan
    antennas:
      - {port: 1, pose: {x: 0.0, y: 2.1336, z: 0.0, theta: -0.7853981633974483}}
      - {port: 2, pose: {x: 2.1336, y: 2.1336, z: 0.0, theta: -2.356194490192345}}
      - {port: 3, pose: {x: 2.1336, y: 0.0, z: 0.0, theta: 2.356194490192345}}
      - {port: 4, pose: {x: 0.0, y: 0.0, z: 0.0, theta: 0.7853981633974483}}
# The tests' one tag, localised from the four antennas' RSSI (the fixed_tag estimator; its
# search area is the square the antennas stand at the corners of).
tags:
  - epc: 303435FC8803D056D15B963F
    estimator: {kind: fixed_tag}
