"""Every numeric tolerance of the test suite, in one place, each with its reason.

float32 arithmetic carries about 6e-8 relative error per operation; a kernel and its
NumPy (float64) reference differ by sums of a few hundred such terms, hence 1e-4-level
relative tolerances for kernel-vs-reference comparisons.
"""

# Kernel against its NumPy reference (same algorithm, float32 vs float64): a few hundred
# accumulated float32 roundings plus the polynomial exp2 (2e-6 relative).
KERNEL_VS_REFERENCE_RTOL = 2e-4
KERNEL_VS_REFERENCE_ATOL = 1e-5

# Numerical quadrature of a phase function over the sphere (4096 x 8192 midpoint grid).
PHASE_INTEGRAL_ATOL = 1e-4
