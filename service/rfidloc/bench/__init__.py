"""Benchmarks: estimators against side-by-side baselines, and the service under load.

``rfidloc bench {estimators,service,all} [--quick] [--json PATH] [--plots DIR]``. Every target
is a ratio measured in one run (ours and the baseline interleaved) or a figure held over a
sustained run; nothing here asserts an absolute time.
"""
