"""mocapclean: clean the motion of deformable meshes with geometric flows in shape space.

The method is Brandt, von Tycowicz and Hildebrandt 2016, *Geometric Flows of Curves in
Shape Space for Processing Motion of Deformable Objects*. Data flows one way:
``io`` (files) -> ``energy`` -> ``reduce`` -> ``flow`` -> ``geodesic`` -> ``report``;
only ``io`` touches files.
"""

import os

# Set before numpy loads its BLAS (import mocapclean before numpy to get it): the flow's linear
# algebra is thousands of small batched systems, which run faster on one BLAS thread than on a
# thread pool (docs/method.md), and farm jobs share their machine; parallelism comes from
# `clean --jobs` processes. A user's own setting wins.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")
del _variable

__version__ = "0.1.0"
