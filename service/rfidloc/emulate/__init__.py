"""Reader emulators: processes that publish what real readers would, over Zenoh.

``rfidloc emulate SCENARIO`` (:mod:`rfidloc.emulate.supervisor`) validates the scenario and
starts one process per unit of :func:`rfidloc.sim.world.units` (a robot with all its readers,
or a fixed reader), each running :mod:`rfidloc.emulate.unit` with its own Zenoh session.
The emulators live outside the service: nothing here imports ``rfidloc.service``; they share
only the wire contract (:mod:`rfidloc.wire`) and the scenario/simulation packages.
"""
