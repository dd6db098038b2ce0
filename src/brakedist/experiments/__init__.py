"""Experiments: one training run, the length sweep, and the full reproduction.

The run's spec and folder live in :mod:`brakedist.runfolder`; a run is trained and scored
by :mod:`brakedist.experiments.runs`.
"""
