"""The compiled code: numba kernels of every sweep (:mod:`.sweeps`) and the typed records they
read, the samplers of the learning loops (:mod:`.sampling`), the prefetch hint
(:mod:`.prefetch`) and qmanip's own numba cache (:mod:`.jitcache`). Importing this package loads
nothing: each module loads numba when it is imported."""
