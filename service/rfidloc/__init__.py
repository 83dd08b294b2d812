"""rfidloc: networked RFID localisation.

Layers, one way: ``rfidloc.core`` (pure estimation: physics and estimators, no I/O),
``rfidloc.reproduce`` (the papers' experiments in simulation, offline), and the service
layer around the core (bus, API, storage, routing).
"""

__version__ = "0.1.0"
