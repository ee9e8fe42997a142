"""Record layouts of the file contracts that core code builds as arrays (numpy only).

Kept apart from the format modules so that core packages can make these tables
without importing h5py.
"""

import numpy as np

#: dtype of the ``/control/targets`` table (ARCHITECTURE §6).
TARGET_DTYPE = np.dtype([
    ("node", np.int64), ("time", np.float64), ("target", np.float64, (3,)),
    ("frame", np.int64), ("slice", np.int64), ("weight", np.float64),
    ("reached", np.bool_), ("error_mm", np.float64),
])
