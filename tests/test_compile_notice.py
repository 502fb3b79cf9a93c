"""The first run on a machine says that it compiles the kernels, and nothing is said on a cache hit."""
import numba

from sylva import kernels


def test_a_compile_is_announced_once_then_each_kernel_as_it_is_done(monkeypatch):
    said = []
    monkeypatch.setattr(kernels.announce_compiles, "installed", False, raising=False)
    kernels.announce_compiles(say=said.append)

    @numba.njit(cache=False)
    def helper(x):
        return x * 2.0

    @numba.njit(cache=False)
    def kernel(x):
        return helper(x) + 1.0

    assert kernel(1.5) == 4.0
    assert len(said) == 2, said
    assert said[0].startswith("sylva: compiling the render kernels, once per machine")
    assert f"about {kernels.COMPILE_SECONDS} s" in said[0]
    # the helper compiled inside the kernel is part of it: one line for the kernel, when it is done
    assert said[1].startswith("sylva: compiled test_compile_notice.") and "kernel (" in said[1] and "kernel 1)" in said[1]
    assert kernel(2.0) == 5.0 and len(said) == 2            # compiled already: nothing more
    kernels.announce_compiles(say=said.append)                # installed once per process
    assert kernel(2) == 5.0 and len(said) == 3 and "kernel 2)" in said[2]   # a new specialisation: its line only
