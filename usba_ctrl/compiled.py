"""CasADi functions compiled to C with the system's compiler, cached as shared libraries.

:func:`compiled` takes a numeric CasADi ``Function`` and returns one that computes the same
thing from a shared library: the function's C code (``Function.generate``) is compiled once with
the system's C compiler and kept in the user's cache directory (``$USBA_CTRL_CACHE_DIR``, else
``$XDG_CACHE_HOME/usba-ctrl/jit``, else ``~/.cache/usba-ctrl/jit``), under a name keyed by a hash
of that code, the CasADi version and the compiler command. Later processes load it from there (``casadi.external``). The first
compilation in a process says so on stderr, once.

:func:`numeric` does the same for a function made by one of the package's factories
(``rod_newton_function(contact)``, ...) and also skips building it: an index in the cache maps
the factory, its arguments and a fingerprint of the package's source to the library, so a warm
cache loads the library without constructing the symbolic function at all.

Without a C compiler, with ``USBA_CTRL_JIT=0``, or if a compilation fails, the function runs on
CasADi's virtual machine instead, with identical results (only slower); a failed compilation is
reported on stderr once.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["compiled", "numeric", "FastFunction", "jit_enabled", "cache_dir", "compiler", "openmp_flags"]

_CFLAGS = ("-O2", "-fPIC", "-shared")
_said: set[str] = set()


def _jit_requested() -> bool:
    return os.environ.get("USBA_CTRL_JIT", "1").strip() != "0"


def jit_enabled() -> bool:
    """Whether :func:`compiled` compiles: not when ``USBA_CTRL_JIT=0`` or no C compiler is found."""
    return _jit_requested() and compiler() is not None


def compiler() -> list[str] | None:
    """The C compiler command (``$CC``, else ``cc``, else ``gcc``), or ``None`` if there is none."""
    cc = os.environ.get("CC")
    candidates = [shlex.split(cc)] if cc else [["cc"], ["gcc"]]
    for cmd in candidates:
        if cmd and shutil.which(cmd[0]):
            return cmd
    return None


def cache_dir() -> Path:
    """Where compiled libraries are kept (created on first use): ``$USBA_CTRL_CACHE_DIR`` if set."""
    if os.environ.get("USBA_CTRL_CACHE_DIR"):
        return Path(os.environ["USBA_CTRL_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "usba-ctrl" / "jit"


def _say_once(key: str, message: str) -> None:
    if key not in _said:
        _said.add(key)
        print(f"usba-ctrl: {message}", file=sys.stderr, flush=True)


def _generate(fn: ca.Function, workdir: Path) -> str:
    name = f"{fn.name()}.c"
    cg = ca.CodeGenerator(name, {"with_header": False, "casadi_int": "long long int"})
    cg.add(fn)
    cg.generate(str(workdir) + os.sep)
    return (workdir / name).read_text()


def _build(source: str, target: Path, cmd: list[str], flags: tuple[str, ...] = ()) -> None:
    """Compile ``source`` into the shared library ``target`` atomically (concurrent builders are safe)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as tmp:
        c_file = Path(tmp) / "f.c"
        c_file.write_text(source)
        lib = Path(tmp) / target.name
        res = subprocess.run([*cmd, *_CFLAGS, *flags, str(c_file), "-o", str(lib), "-lm"], capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(" ".join((res.stderr or res.stdout).split())[:300] or f"exit {res.returncode}")
        os.replace(lib, target)


def _library(fn: ca.Function, flags: tuple[str, ...] = ()) -> Path:
    """The compiled library of ``fn`` in the cache, built if missing (raises on failure)."""
    cmd = compiler()
    if cmd is None:
        raise RuntimeError("no C compiler")
    with tempfile.TemporaryDirectory(prefix="usba-ctrl-gen-") as tmp:
        source = _generate(fn, Path(tmp))
    digest = hashlib.sha256("\0".join([source, ca.__version__, " ".join(cmd + list(_CFLAGS) + list(flags))]).encode()).hexdigest()
    target = cache_dir() / f"{fn.name()}-{digest[:20]}.so"
    if not target.exists():
        _say_once("compile", f"compiling the model's functions to C (once; cached in {cache_dir()})")
        _build(source, target, cmd, flags)
    return target


_OPENMP_PROBE = "#include <omp.h>\nint probe(void) { int n = 0;\n#pragma omp parallel reduction(+:n)\nn += 1;\nreturn n; }\n"


@functools.lru_cache(maxsize=1)
def openmp_flags() -> tuple[str, ...] | None:
    """The compiler flags of OpenMP (``("-fopenmp",)``) if the C compiler builds with them, else ``None``.

    CasADi maps made with ``parallelization="openmp"`` then run on every core once compiled; on
    CasADi's virtual machine (which this CasADi build runs serially) use ``"serial"`` instead.
    """
    cmd = compiler()
    if cmd is None or not _jit_requested():
        return None
    with tempfile.TemporaryDirectory(prefix="usba-ctrl-omp-") as tmp:
        c_file, lib = Path(tmp) / "probe.c", Path(tmp) / "probe.so"
        c_file.write_text(_OPENMP_PROBE)
        res = subprocess.run([*cmd, *_CFLAGS, "-fopenmp", str(c_file), "-o", str(lib)], capture_output=True)
    return ("-fopenmp",) if res.returncode == 0 else None


def _use_vm() -> bool:
    if _jit_requested() and compiler() is None:
        _say_once("no-cc", "no C compiler found: CasADi functions run on its virtual machine (slower)")
    return not jit_enabled()


def _external(fn: ca.Function, flags: tuple[str, ...] = ()) -> tuple[ca.Function, Path | None]:
    """``fn`` loaded from its compiled library and that library, or ``fn`` itself (said once) and
    ``None`` if the compilation failed."""
    try:
        lib = _library(fn, flags)
        return ca.external(fn.name(), str(lib)), lib
    except (OSError, RuntimeError) as exc:
        _say_once("fail", f"compiling {fn.name()} failed ({' '.join(str(exc).split())[:200]}); "
                          "running it on CasADi's virtual machine")
        return fn, None


def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` from a compiled shared library (built on first use), or ``fn`` itself without a compiler.

    Parameters
    ----------
    fn : a CasADi Function whose C code can be generated (SX, MX, maps, ``fast_newton`` rootfinders)

    Returns
    -------
    casadi.Function
        Same inputs, outputs and names; derivatives are not carried over, so take Jacobians of the
        symbolic function before compiling.
    """
    return fn if _use_vm() else _external(fn)[0]


@functools.lru_cache(maxsize=1)
def _source_fingerprint() -> str:
    """A hash of the package's source: any change to the code that builds a function invalidates it."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256(ca.__version__.encode())
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


class FastFunction:
    """A numeric CasADi Function called through preallocated buffers (``Function.buffer``).

    Calling a Function from Python converts every argument and result to and from ``DM``, about
    40 µs a call here, more than a compiled rod takes to integrate. This wrapper copies the
    arguments into fixed numpy buffers and returns the results as new numpy arrays shaped as
    ``numpy.asarray(DM)`` would be (dense, 2-D), about 2 µs of overhead.
    """

    def __init__(self, fn: ca.Function):
        self.function = fn
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._direct = not all(fn.sparsity_in(i).is_dense() for i in range(fn.n_in()))
        self._out = []
        for i in range(fn.n_out()):
            sp = fn.sparsity_out(i)
            rows, cols = sp.get_triplet()
            self._out.append((sp.size1(), sp.size2(), sp.is_dense(), np.array(rows, int), np.array(cols, int)))
        self._flat = []  # (dense buffer, result, where its nonzeros go in it or None if dense)
        for res, (n1, n2, dense, rows, cols) in zip(self._res, self._out):
            self._flat.append((res, res, None) if dense else (np.zeros(n1 * n2), res, cols * n1 + rows))
        self._dense = [d for d, _, _ in self._flat]
        self._buffer, self._trigger = fn.buffer()
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buffer.set_res(i, memoryview(r))

    def __call__(self, *args):
        if self._direct:  # a sparse input: the ordinary call
            outs = [np.asarray(v) for v in self.function(*args)] if self.function.n_out() > 1 \
                else [np.asarray(self.function(*args))]
            return outs[0] if len(outs) == 1 else tuple(outs)
        if len(args) != len(self._args):
            raise TypeError(f"{self.function.name()} takes {len(self._args)} arguments, got {len(args)}")
        for i, (buf, a) in enumerate(zip(self._args, args)):
            a = np.asarray(a, dtype=float)
            if a.size != buf.size:
                raise TypeError(f"{self.function.name()}: argument {i} has {a.size} entries, expected {buf.size}")
            buf[:] = a.ravel(order="F")
        self._trigger()
        outs = []
        for res, (n1, n2, dense, rows, cols) in zip(self._res, self._out):
            if dense:
                outs.append(res.reshape((n1, n2), order="F").copy())
            else:
                full = np.zeros((n1, n2))
                full[rows, cols] = res
                outs.append(full)
        return outs[0] if len(outs) == 1 else tuple(outs)

    def flat(self, *args) -> list[np.ndarray]:
        """The call on flat (column-major) dense arguments, returning the results as flat dense
        column-major buffers, overwritten by the next call. For the hottest loops, where the
        reshaping and copying of :meth:`__call__` is a fifth of the time; no checks."""
        for buf, a in zip(self._args, args):
            buf[:] = a
        self._trigger()
        for dense, res, at in self._flat:
            if at is not None:
                dense[at] = res
        return self._dense

    def __getattr__(self, name):
        return getattr(self.function, name)


_loaded: dict[tuple, FastFunction] = {}


def numeric(factory: Callable[..., ca.Function], *args, flags: tuple[str, ...] = ()) -> FastFunction:
    """``factory(*args)`` compiled (:func:`compiled`), loaded from the cache without building it when
    possible, and called through buffers (:class:`FastFunction`).

    ``factory`` is a module-level function of hashable arguments that returns a CasADi Function
    and depends on nothing but its arguments and the package's source; ``flags`` are extra
    compiler flags (e.g. :func:`openmp_flags`).
    """
    key = (factory.__module__, factory.__qualname__, args, flags)
    if key in _loaded:
        return _loaded[key]
    if _use_vm():
        fn = factory(*args)
    else:
        name = hashlib.sha256(repr((key, _source_fingerprint(), compiler(), _CFLAGS)).encode()).hexdigest()[:24]
        index = cache_dir() / "index" / f"{name}.txt"
        fn = None
        try:
            lib = cache_dir() / index.read_text().strip()
            if lib.is_file():
                fn = ca.external(lib.name.rsplit("-", 1)[0], str(lib))
        except (OSError, RuntimeError):
            fn = None
        if fn is None:
            fn, lib = _external(factory(*args), flags)
            if lib is not None:
                try:
                    index.parent.mkdir(parents=True, exist_ok=True)
                    tmp = index.with_name(f".{index.name}.{os.getpid()}")
                    tmp.write_text(lib.name)
                    os.replace(tmp, index)
                except OSError:
                    pass  # no index: the next process builds the function and finds its library
    _loaded[key] = FastFunction(fn)
    return _loaded[key]
