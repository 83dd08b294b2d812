"""Estimators: one state object per paper, built from a validated config and a seed."""
