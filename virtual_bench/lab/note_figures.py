"""The note's published figures that the lab's closure compares with (note 5.1, 5.2).

Arrays are in `core.constants` order (Px Py Pz mm, tx ty mrad, F mm, psi mrad, Dx Dy x1,
D unprinted); None where the note gives nothing. Table 6's zeros are printed to three
places: the lab takes half the last digit (0.0005) as their size. This module holds
numbers only.
"""
from __future__ import annotations

import numpy as np

#: Table 4's "Error" row: each constant's standard deviation for a camera, analytic.
TABLE4_ERROR = np.array([0.004, 0.003, 0.730, 0.020, 0.020, 0.071, 0.107, np.nan, np.nan])
#: Table 5's "Error" row: the same, global fit.
TABLE5_ERROR = np.array([0.005, 0.008, 0.971, 0.018, 0.015, 0.084, 0.140, 0.621e-3,
                         0.587e-3])
#: Table 6's standard deviation of analytic minus global over 8 cameras.
TABLE6_STD = np.array([0.0005, 0.001, 0.067, 0.0005, 0.0005, 0.024, 0.097, 0.42e-3,
                       0.131e-3])
#: Table 7's standard deviation of second minus first calibration (analytic), 8 cameras.
TABLE7_STD = np.array([0.007, 0.007, 0.952, 0.006, 0.003, 0.105, 0.137, 0.104e-3,
                       0.071e-3])
#: Freiburg (5.2), urad: the 4 m test's RMS sagitta and absolute errors; the 16 m test's
#: RMS error of the moving sources against range (m): about 6 at 4 m, 2 at 12 m.
FREIBURG_4M = {"sagitta_rms_urad": 7.2, "absolute_rms_urad": 42.0}
FREIBURG_16M_BY_RANGE = {4.15: 6.0, 12.19: 2.0}
