"""Plots: metric curves and confusion matrices, training curves and prediction grids.

Drawing only: every function takes the numbers it draws (a metrics dict, a results.csv, a batch)
and writes image files with matplotlib's object API (no global backend is selected).
"""
