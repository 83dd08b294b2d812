"""The simulated physical world: truth motion and the reads real hardware would report.

One definition shared by the paper reproductions (``rfidloc.reproduce``) and the reader
emulators (``rfidloc.emulate``):

- :mod:`rfidloc.sim.motion`: routes driven at a speed, frame changes, noisy odometry;
- :mod:`rfidloc.sim.uhf`: Deyle's 6-antenna power sweep from :mod:`rfidloc.core.rf`'s
  incident power, with the true hardware's mismatch (pattern ripple, pointing and gain
  errors, threshold spread, shadowing, reflection loss);
- :mod:`rfidloc.sim.rssi`: Saab's fixed-antenna RSSI from :mod:`rfidloc.core.pathloss`,
  log-normal shadowing, quantised to the reader's resolution;
- :mod:`rfidloc.sim.floor`: Mi's HF readers detecting floor tags by the detection sphere of
  :mod:`rfidloc.core.hf`, with tag installation error;
- :mod:`rfidloc.sim.world`: a scenario turned into per-process streams of wire messages.

Every draw comes from a seeded ``numpy.random.Generator``: a stream is a pure function of
(scenario, seed, epoch).
"""
