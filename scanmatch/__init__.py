"""Scan matching on occupancy grids: plain arrays in, never imports rbpf.

The grid layout every kernel here reads is described in :mod:`scanmatch.tiles`.
"""
