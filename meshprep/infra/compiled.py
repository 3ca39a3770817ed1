"""How meshprep compiles its hot loops (numba, GIL-free), so that a worker thread spends
its time in Embree and not in numpy temporaries.

Two rules keep the loops fast. The kernels use numpy's error model (a division by zero
gives inf and raises nothing), so LLVM may vectorise them. And a helper takes and returns
scalars only: numba counts references on every array passed to a function, inlined or not,
with two atomic operations per array per call — with both threads on the same arrays that
cost more than the ray generation itself. LLVM may also fuse a multiply and an add
(``contract``: about 10 % off the ray generators); nothing else of IEEE arithmetic is
relaxed (NaN and inf keep their meaning). Results are the same from run to run on one
machine; on another CPU, where LLVM fuses differently, a coordinate can differ in the last
bit of a float64 before it is rounded to the float32 that Embree receives.
"""

import numba as nb

#: a compiled kernel (arrays in and out)
jit = nb.njit(nogil=True, cache=True, error_model="numpy", fastmath={"contract"})
#: a compiled helper of kernels: scalars in, scalars out, always inlined
helper = nb.njit(nogil=True, cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
#: a compiled kernel whose float arithmetic is numpy's to the bit (no fused multiply-add): for
#: loops that replace a numpy expression whose results files hold (the synthetic scene's noise)
exact = nb.njit(nogil=True, cache=True, error_model="numpy")
