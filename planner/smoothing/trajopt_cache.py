"""The cache of built ``trajopt`` solvers: serialised CasADi functions and compiled shared libraries.

A built NLP (:func:`planner.smoothing.trajopt_nlp.build_nlp`) is kept in
:func:`planner.core.cache.cache_dir` ``/trajopt`` under a key
(:func:`cache_key`): a digest of the structure, the kinematics and path
graphs, the IPOPT options, the CasADi and Pinocchio versions, the compiler
(for a compiled entry) and :data:`FORMAT_VERSION`; a change to any of them
builds anew. An entry (:class:`CacheEntry`) holds the auxiliary functions of
:data:`planner.smoothing.trajopt_nlp.AUX`, a JSON of facts, and either the
serialised solver (interpreted: CasADi's virtual machine evaluates the
derivatives) or ``<key>.nlp.so``, the NLP's functions and derivatives
(``generate_dependencies``) compiled by the system C compiler
(:func:`compile_library`). Files are written atomically, so concurrent runs
never read half a file.

Compiling runs in the foreground: :func:`compile_library` waits for the
compiler (a minute or two of ``cc -O1`` and several GB of compiler memory for
the comparison's problem) and leaves no process behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import casadi as ca
import pinocchio as pin

from planner.smoothing.trajopt_nlp import AUX, TrajoptStructure

#: bump when the NLP's formulation changes: persisted solvers of another format are never read
FORMAT_VERSION = 3
#: flags of the C compiler for the generated derivatives
CFLAGS = ("-O1",)
#: the longest a compile may take before it is abandoned, s
COMPILE_TIMEOUT_S = 1800


def c_compiler() -> str | None:
    """The C compiler for the NLP's derivatives: ``$CC``, else ``cc`` or ``gcc`` on the PATH; None without one."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compiler_id(cc: str) -> str:
    """The first line of ``cc --version`` (the compiler's name and version), or ``cc`` itself when it says nothing."""
    try:
        return subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout.splitlines()[0]
    except (OSError, IndexError, subprocess.SubprocessError):
        return cc


def digest(f: ca.Function) -> str:
    """A digest of a CasADi function's serialisation (its exact expression graph)."""
    return hashlib.sha1(f.serialize().encode()).hexdigest()


def cache_key(structure: TrajoptStructure, chain: ca.Function, point_of: ca.Function, options: dict,
              compiler: str | None) -> str:
    """The key of a built solver (see the module docstring); ``compiler``: :func:`compiler_id`, None if interpreted."""
    parts = {
        "format": FORMAT_VERSION, "structure": asdict(structure), "chain": digest(chain), "path": digest(point_of),
        "options": sorted((k, repr(v)) for k, v in options.items()),
        "casadi": ca.__version__, "pinocchio": pin.__version__, "compiler": compiler,
    }
    return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]


def write_atomic(path: Path, write) -> None:
    """``write(tmp_name)`` then rename onto ``path`` (concurrent runs never read half a file)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".part")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@dataclass(frozen=True)
class Loaded:
    """A solver read back from the cache: the IPOPT ``nlpsol``, the auxiliary functions and the entry's facts."""

    solver: ca.Function
    aux: dict
    meta: dict


@dataclass(frozen=True)
class CacheEntry:
    """One built solver in the cache folder ``folder`` under ``key``; ``compiled``: a shared library, not a
    serialised solver."""

    folder: Path
    key: str
    compiled: bool

    @property
    def files(self) -> dict[str, Path]:
        """The entry's files: one per auxiliary function, ``solver`` and ``meta``."""
        files = {name: self.folder / f"{self.key}.{name}.casadi" for name in AUX}
        files["solver"] = self.folder / (f"{self.key}.nlp.so" if self.compiled else f"{self.key}.solver.casadi")
        files["meta"] = self.folder / f"{self.key}.json"
        return files

    def load(self, options: dict) -> Loaded | None:
        """The entry with the IPOPT ``options``, or None when it is incomplete, damaged or foreign."""
        files = self.files
        if not all(f.exists() for f in files.values()):
            return None
        try:
            meta = json.loads(files["meta"].read_text())
            aux = {name: ca.Function.load(str(files[name])) for name in AUX}
            solver = (ca.nlpsol("trajopt", "ipopt", str(files["solver"]), options) if self.compiled
                      else ca.Function.load(str(files["solver"])))
        except Exception:  # a damaged or foreign entry: build anew
            return None
        return Loaded(solver, aux, meta)

    def save(self, solver: ca.Function, aux: dict, meta: dict) -> bool:
        """Write the auxiliary functions, the facts ``meta`` and (interpreted) the solver; False when not
        persisted (then the next run builds again). A compiled entry's library is written by
        :func:`compile_library`."""
        files = self.files
        try:
            for name in AUX:
                write_atomic(files[name], lambda tmp, f=aux[name]: f.save(tmp))
            if not self.compiled:
                write_atomic(files["solver"], lambda tmp: solver.save(tmp))
            write_atomic(files["meta"], lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=1)))
        except (OSError, RuntimeError):
            return False
        return True


def generate_c(solver: ca.Function, work: Path, key: str) -> Path:
    """The C source of the NLP's functions and derivatives (``generate_dependencies``) in ``work``."""
    c_file = work / f"trajopt_{key}.c"
    cwd = os.getcwd()
    os.chdir(work)  # generate_dependencies takes a bare file name and writes into the working directory
    try:
        solver.generate_dependencies(c_file.name, {"with_header": False})
    finally:
        os.chdir(cwd)
    return c_file


def compile_library(solver: ca.Function, cc: str, out_dir: Path | None, key: str,
                    extra: tuple[ca.Function, ...] = ()) -> Path:
    """Compile the NLP of ``solver`` into ``<key>.nlp.so`` in ``out_dir`` (a temp dir when None), in the foreground.

    Generates the C code (with that of the functions ``extra``, by their names: a derivative the solver was
    given, e.g. its ``hess_lag`` as ``nlp_hess_l``, is not among its generated dependencies), runs ``cc`` and
    waits for it (at most :data:`COMPILE_TIMEOUT_S`); the library appears under its name only once complete.

    Raises:
        subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError: the compiler failed.
    """
    work = Path(tempfile.mkdtemp(prefix="trajopt-cc-"))
    try:
        c_files = [generate_c(solver, work, key)]
        cwd = os.getcwd()
        os.chdir(work)  # generate takes a bare file name (a C identifier) and writes into the working directory
        try:
            for f in extra:
                c_files.append(work / f"{f.name()}_{key}.c")
                f.generate(c_files[-1].name, {"with_header": False})
        finally:
            os.chdir(cwd)
        out = out_dir if out_dir is not None else Path(tempfile.mkdtemp(prefix="trajopt-so-"))
        so = out / f"{key}.nlp.so"
        tmp_so = out / f"{so.name}.{os.getpid()}.part"
        subprocess.run([cc, *CFLAGS, "-fPIC", "-shared", *map(str, c_files), "-o", str(tmp_so), "-lm"],
                       check=True, capture_output=True, timeout=COMPILE_TIMEOUT_S)
        os.replace(tmp_so, so)
        return so
    finally:
        shutil.rmtree(work, ignore_errors=True)
