"""Collected, labelled scenes: the collector and the training-time dataset."""
