"""All OpenCL runtime glue: registering other OpenCL runtimes with the ICD loader, device choice,
program builds from kernels/ with -D constants, kernels fetched once, buffers. Nothing else in
tilecast imports pyopencl."""
from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import threading
import warnings
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import DeviceError, TilecastError

try:
    import pyopencl as cl
except ImportError as e:  # pragma: no cover - pyopencl is a hard dependency
    raise DeviceError(f"pyopencl is not installed ({e}); reinstall tilecast") from None

mf = cl.mem_flags


def kernel_dir() -> Path:
    """kernels/ of the source tree in an editable install, tilecast/kernels in a wheel."""
    src = Path(__file__).resolve().parents[2] / "kernels"
    if (src / "render.cl").exists():
        return src
    return Path(str(resources.files("tilecast") / "kernels"))


# OpenCL runtimes that install from PyPI but whose ICD file the ICD loader does not find by itself:
# name -> (library under PREFIX/lib, what installs it, substring of its platform name).
ICD_RUNTIMES = {
    "intel": ("libintelocl.so", "pip install intel-opencl-rt intel-cmplr-lib-rt (or tilecast[intel])",
              "Intel(R) OpenCL"),
}
_SYSTEM_VENDORS = Path("/etc/OpenCL/vendors")
_platforms_listed = False          # set at this process's first platform query through clrt


def find_icd_library(name, prefixes=None):
    """The absolute path of ICD_RUNTIMES[name]'s library under PREFIX/lib for the first prefix
    holding it (default: this Python's environment, then its base installation), else None."""
    filename = ICD_RUNTIMES[name][0]
    for prefix in prefixes or dict.fromkeys((sys.prefix, sys.base_prefix)):
        lib = Path(prefix) / "lib" / filename
        if lib.is_file():
            return lib.resolve()
    return None


def icd_env(name, prefix=None, cache_dir=None, env=None):
    """The environment (a copy of env, default os.environ) in which the OpenCL ICD loader also finds
    the runtime ICD_RUNTIMES[name] installed under prefix (default: this Python's environment).

    The loader reads ICD files (one line: a library's absolute path) from OCL_ICD_VENDORS, else from
    /etc/OpenCL/vendors; pip's packages bring the library but no usable ICD file (Intel's names a
    placeholder path). This writes a folder under the tilecast cache dir (or the temporary folder
    where that is unusable) holding the runtime's ICD file beside copies of those the loader found
    before (so a registered runtime hides no other), and sets OCL_ICD_VENDORS to it and
    LD_LIBRARY_PATH to begin with the library's folder, where its own dependencies lie.

    The loader reads OCL_ICD_VENDORS once, at a process's first platform query: use the result as
    a subprocess's env, or register_icd() before anything in this process has asked for platforms.
    Raises DeviceError, saying how to install it, where the library is not found."""
    if name not in ICD_RUNTIMES:
        raise DeviceError(f"unknown OpenCL runtime {name!r}; known: {', '.join(sorted(ICD_RUNTIMES))}")
    library, install, _ = ICD_RUNTIMES[name]
    lib = find_icd_library(name, None if prefix is None else [prefix])
    if lib is None:
        where = prefix or " or ".join(dict.fromkeys((sys.prefix, sys.base_prefix)))
        raise DeviceError(f"the {name} OpenCL runtime is not installed: no lib/{library} under {where} "
                          f"({install})")
    env = dict(os.environ if env is None else env)
    files = {f"tilecast-{name}.icd": f"{lib}\n"}
    before = env.get("OCL_ICD_VENDORS")
    before = Path(before) if before else _SYSTEM_VENDORS
    for icd in ([before] if before.is_file() else sorted(before.glob("*.icd")) if before.is_dir() else []):
        try:
            files.setdefault(icd.name, icd.read_text())
        except OSError:
            pass
    digest = hashlib.sha256(repr(sorted(files.items())).encode()).hexdigest()[:16]
    folder = _write_icd_folder(files, digest, cache_dir)
    env["OCL_ICD_VENDORS"] = str(folder)
    env["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, (str(lib.parent), env.get("LD_LIBRARY_PATH"))))
    return env


def _write_icd_folder(files, digest, cache_dir):
    from .atomic import atomic_write
    from .preprocess import default_cache_dir
    for base in (Path(cache_dir or default_cache_dir()), Path(tempfile.gettempdir()) / f"tilecast-{os.getuid()}"):
        folder = base / "opencl-vendors" / digest
        try:
            folder.mkdir(parents=True, exist_ok=True)
            for fname, text in files.items():
                path = folder / fname
                if not path.is_file() or path.read_text() != text:
                    atomic_write(path, lambda f, text=text: f.write(text.encode()))
            return folder
        except (OSError, TilecastError):
            continue
    raise DeviceError("could not write an OpenCL ICD folder under the tilecast cache dir nor the temporary folder")


def register_icd(name, prefix=None, cache_dir=None):
    """Make the runtime ICD_RUNTIMES[name] visible to this process (icd_env applied to os.environ).
    Only before this process's first platform query: the ICD loader reads OCL_ICD_VENDORS once.
    Returns the platform-name substring that selects the runtime (a device spec)."""
    if _platforms_listed:
        raise DeviceError(f"register_icd({name!r}) came after this process listed its OpenCL platforms; the "
                          "ICD loader reads OCL_ICD_VENDORS only once, so run a new process with the "
                          "environment of clrt.icd_env()")
    env = icd_env(name, prefix, cache_dir)
    for var in ("OCL_ICD_VENDORS", "LD_LIBRARY_PATH"):
        os.environ[var] = env[var]
    return ICD_RUNTIMES[name][2]


def _register_from_env():
    """TILECAST_ICD=NAME[,NAME...] registers those runtimes at the first platform query (a way to
    use them from the command line: TILECAST_ICD=intel tilecast bench --device Intel)."""
    for name in filter(None, (os.environ.get("TILECAST_ICD") or "").replace(" ", "").split(",")):
        register_icd(name)


def _is_pocl(platform):
    return "portable computing language" in platform.name.lower() or "pocl" in platform.version.lower()


def _is_system_pocl(platform):
    """A distribution's PoCL (e.g. Debian's pocl-opencl-icd says "PoCL 3.1+debian") rather than the
    pocl-binary-distribution wheel that tilecast's install brings."""
    version = platform.version.lower()
    return any(f"+{distro}" in version for distro in ("debian", "ubuntu", "fedora", "suse", "arch"))


def list_devices():
    """(platform, device) pairs of every device: the PoCL that tilecast's install brings first (so
    every machine with a fresh install renders with the same build), then other PoCLs, then the rest."""
    global _platforms_listed
    out = []
    if not _platforms_listed:
        _register_from_env()
        _platforms_listed = True
    try:
        platforms = cl.get_platforms()
    except cl.Error as e:
        raise DeviceError(f"no OpenCL platform found ({e}); is pocl-binary-distribution installed?") from None
    for p in sorted(platforms, key=lambda p: (not _is_pocl(p), _is_system_pocl(p))):
        for d in p.get_devices():
            out.append((p, d))
    return out


def choose_device(spec=None):
    """spec: None (PYOPENCL_CTX, else the first PoCL CPU device), 'P:D' indices as pyopencl's
    PYOPENCL_CTX, or a substring of the platform version/name or device name."""
    if spec is not None and not str(spec).strip():
        # (An empty environment variable means the default; an empty --device is a slip.)
        raise DeviceError(f"device {spec!r} is empty: name a device, or leave the option out for the default")
    spec = spec if spec is not None else os.environ.get("TILECAST_DEVICE") or os.environ.get("PYOPENCL_CTX")
    devices = list_devices()
    if not devices:
        raise DeviceError("no OpenCL device found; is pocl-binary-distribution installed?")
    if not spec:
        cpu = [d for p, d in devices if d.type & cl.device_type.CPU]
        return (cpu or [d for _, d in devices])[0]
    if ":" in spec and all(part.isdigit() for part in spec.split(":")):
        pi, di = (int(x) for x in spec.split(":"))
        plats = cl.get_platforms()
        try:
            return plats[pi].get_devices()[di]
        except IndexError:
            raise DeviceError(f"OpenCL device {spec!r} does not exist") from None
    for p, d in devices:
        if spec.lower() in f"{p.name} {p.version} {d.name}".lower():
            return d
    raise DeviceError(f"no OpenCL device matches {spec!r}; found: "
                      + "; ".join(f"{p.version} / {d.name}" for p, d in devices))


def _kernel_key(source_name, name, defines):
    return source_name, name, tuple(sorted(defines.items()))


class Runtime:
    """A context and queue on one device, with programs built per option set."""

    def __init__(self, device=None, kernels=None):
        """kernels: a folder to build the kernels from instead of the installed ones (an A/B of two
        kernel versions in one process: `python -m tilecast.bench.kernel_ab`)."""
        if device is None or isinstance(device, str):
            device = choose_device(device)
        self.device = device
        self.ctx = cl.Context([device])
        self.queue = cl.CommandQueue(self.ctx)
        self.compute_units = device.max_compute_units
        self.is_cpu = bool(device.type & cl.device_type.CPU)
        # A CPU device reads host memory in place through USE_HOST_PTR (measured on PoCL: no second
        # copy of a 1 GiB buffer); elsewhere (Oclgrind, GPUs) read-only data is copied as usual.
        self.zero_copy = self.is_cpu and "Portable Computing Language" in device.platform.name
        # Oclgrind runs a kernel inside the wait of the thread that waits; with --uninitialized that
        # segfaulted (rc 139, every time) when the wait was in finish()'s helper thread.
        self.is_simulator = "oclgrind" in device.platform.name.lower()
        self.kernel_dir = Path(kernels) if kernels is not None else kernel_dir()
        if not (self.kernel_dir / "render.cl").exists():
            raise DeviceError(f"no render.cl in the kernels folder {self.kernel_dir}")
        self._programs = {}
        self._launched = set()

    def first_launch(self, source_name, name, defines):
        """True the first time it is asked for this kernel and option set, then False: a CPU runtime
        builds a kernel's work-group function at its first launch (PoCL: about a second with a cold
        cache), which a caller that times launches keeps out of the timed one."""
        key = _kernel_key(source_name, name, defines)
        if key in self._launched:
            return False
        self._launched.add(key)
        return True

    def describe(self):
        d = self.device
        return {"device": d.name.strip(), "platform": d.platform.name, "platform_version": d.platform.version,
                "driver": d.driver_version, "compute_units": d.max_compute_units}

    def program(self, source_name, defines):
        """Build kernels/<source_name> with -I kernels and -D of each define (cached per option set)."""
        key = (source_name, tuple(sorted(defines.items())))
        prg = self._programs.get(key)
        if prg is None:
            kdir = self.kernel_dir
            src = (kdir / source_name).read_text()
            # -w: PoCL's compiler prints its warning count on stderr (the 16-lane variant's AVX ABI
            # notes on CPUs without AVX-512) in the middle of a command's output.
            opts = [f"-I{kdir}", "-cl-std=CL1.2", "-w"] + [f"-D{k}={v}" for k, v in sorted(defines.items())]
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    prg = cl.Program(self.ctx, src).build(options=opts)
            except cl.Error as e:
                raise DeviceError(f"building kernels/{source_name} failed with {opts}:\n{e}") from None
            self._programs[key] = prg
        return prg

    def kernel(self, source_name, name, defines):
        prg = self.program(source_name, defines)
        key = _kernel_key(source_name, name, defines)
        kern = self._programs.get(key)
        if kern is None:
            kern = cl.Kernel(prg, name)
            self._programs[key] = kern
        return kern

    def to_device(self, array, writable=False):
        """array on the device; read-only for kernels unless writable. On a zero-copy device a
        read-only buffer uses the host array's memory (the buffer keeps the array alive), so a
        volume's bricks are not held twice; anything else is a copy."""
        a = np.ascontiguousarray(array)
        if a.nbytes == 0:
            a = np.zeros(1, a.dtype)  # OpenCL refuses zero-sized buffers
        if writable:
            return cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=a)
        return cl.Buffer(self.ctx, mf.READ_ONLY | (mf.USE_HOST_PTR if self.zero_copy else mf.COPY_HOST_PTR), hostbuf=a)

    def empty(self, nbytes):
        return cl.Buffer(self.ctx, mf.READ_WRITE, size=max(int(nbytes), 1))

    def read(self, buf, out):
        cl.enqueue_copy(self.queue, out, buf)
        return out

    def finish(self):
        """queue.finish(), in a helper thread so that Ctrl-C still reaches the caller (a blocking
        wait inside the OpenCL runtime would hold KeyboardInterrupt back until the kernel ends);
        on Oclgrind in this thread (see is_simulator)."""
        if self.is_simulator:
            self.queue.finish()
            return
        failure = []

        def wait():
            try:
                self.queue.finish()
            except BaseException as e:      # handed to the caller below
                failure.append(e)
        waiter = threading.Thread(target=wait, name="tilecast-finish", daemon=True)
        waiter.start()
        while waiter.is_alive():
            waiter.join(0.05)
        if failure:
            raise failure[0]


@lru_cache(maxsize=None)
def default_runtime(spec=None):
    return Runtime(spec)
