"""The papers' experiments, run offline in simulation, and their tables side by side.

Each paper has a module (``deyle``, ``saab``, ``mi``) exposing
``run(*, quick, seed, plots_dir, progress) -> PaperResult``; :mod:`.runner` runs them and
writes JSON and Markdown. This package sits outside the pure core: it may write plot files.
"""
