"""Pure estimation core: RF physics and estimators.

No network, no files, no global state; every random draw comes from a generator the caller
seeds, so a run is deterministic for a given seed.
"""
