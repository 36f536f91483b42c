"""Baselines trained and evaluated through the same scripts as RAVEN (``--policy diffpo``)."""
