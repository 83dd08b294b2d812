# Saab & Msheik's Section VI experiment as a live scene: one fixed antenna at the origin
# with its main beam along +y runs 10 inventory rounds per second (10 tags: about 100 tag
# reads per second); three tagged objects (three or four tags, 40 or 80 cm apart) stand at the paper's centroid positions (1.25-2.75 m,
# -30..30 degrees) in the four rotations and are moved every 10 s. RSSI follows eq. 3 with
# 1 dB shadowing, quantised to Delta P = 1 dB; the true antenna loss (flat to 28 degrees,
# 2.4e-3 dB/deg^2) is not the matcher's model (30 degrees, 2.2e-3), as in the reproduction.
# Generated once by a short script (placements from the paper's polar centroids).
name: saab-section6
description: 'Saab & Msheik Section VI: one fixed antenna, 3 tagged objects (M=3/4, 40/80 cm), moved every
  10 s'
duration_s: 60
site:
  v: 1
  name: saab-section6
  description: Saab & Msheik single-antenna object localisation (Section VI layout)
  readers:
  - id: saab-fixed
    band: uhf
    antennas:
    - port: 1
      pose:
        x: 0.0
        y: 0.0
        theta: 1.570796326795
  objects:
  - id: box-40cm-m3
    tags:
    - epc: 5AB000
      x: 0.0
      y: 0.0
    - epc: 5AB001
      x: 0.4
      y: 0.0
    - epc: 5AB002
      x: 0.0
      y: 0.4
    observed_by:
      reader: saab-fixed
      antenna: 1
  - id: box-80cm-m3
    tags:
    - epc: 5AB100
      x: 0.0
      y: 0.0
    - epc: 5AB101
      x: 0.8
      y: 0.0
    - epc: 5AB102
      x: 0.0
      y: 0.8
    observed_by:
      reader: saab-fixed
      antenna: 1
  - id: box-80cm-m4
    tags:
    - epc: 5AB200
      x: 0.0
      y: 0.0
    - epc: 5AB201
      x: 0.8
      y: 0.0
    - epc: 5AB202
      x: 0.8
      y: 0.8
    - epc: 5AB203
      x: 0.0
      y: 0.8
    observed_by:
      reader: saab-fixed
      antenna: 1
world:
  objects:
  - id: box-40cm-m3
    placements:
    - t_s: 0.0
      x: 0.3196
      y: 1.557
      theta: 0.0
    - t_s: 10.0
      x: -0.449
      y: 2.04
      theta: 1.570796
    - t_s: 20.0
      x: 0.1333
      y: 1.3833
      theta: 3.141593
    - t_s: 30.0
      x: 1.2417
      y: 2.5149
      theta: -1.570796
    - t_s: 40.0
      x: -1.0083
      y: 1.3822
      theta: 0.0
    - t_s: 50.0
      x: 0.1333
      y: 2.3833
      theta: 3.141593
  - id: box-80cm-m3
    placements:
    - t_s: 0.0
      x: 0.2667
      y: 1.9833
      theta: 1.570796
    - t_s: 10.0
      x: 1.1417
      y: 1.7822
      theta: 3.141593
    - t_s: 20.0
      x: -0.9784
      y: 2.3896
      theta: 0.0
    - t_s: 30.0
      x: -0.5902
      y: 1.4741
      theta: -1.570796
    - t_s: 40.0
      x: 0.3157
      y: 1.9067
      theta: 0.0
    - t_s: 50.0
      x: 0.2667
      y: 1.4833
      theta: 1.570796
  - id: box-80cm-m4
    placements:
    - t_s: 0.0
      x: -0.4
      y: 2.35
      theta: 0.0
    - t_s: 10.0
      x: -1.525
      y: 2.3486
      theta: -1.570796
    - t_s: 20.0
      x: -0.0529
      y: 2.0904
      theta: 3.141593
    - t_s: 30.0
      x: 1.1118
      y: 2.2563
      theta: 1.570796
    - t_s: 40.0
      x: -0.0765
      y: 0.8074
      theta: 0.0
    - t_s: 50.0
      x: 1.525
      y: 2.3486
      theta: 3.141593
  fixed:
    sigma_db: 1.0
    delta_p_db: 1.0
    read_rate_hz: 10.0
    sensitivity_dbm: -90.0
    true_path_loss:
      p_r_d0_dbm: -40.0
      d0_m: 1.0
      q: 2.0
      angle_loss:
        kind: piecewise
        flat_half_width_deg: 28.0
        coeff_db_per_deg2: 0.0024
