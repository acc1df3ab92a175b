"""How ajcli's compiled loops (numba) are compiled: the one set of options of the kernel and its parts.

Cached machine code (next to the package, or numba's user-wide cache where that is not
writable), numpy's division semantics, and fused multiply-adds allowed
(``fastmath={"contract"}``: no reassociation, no approximations), as kernel.py's module
docstring explains.
"""

__all__ = ["KERNEL_COMPILE"]

KERNEL_COMPILE = dict(cache=True, error_model="numpy", fastmath={"contract"})
