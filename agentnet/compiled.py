"""The compiled backend: psi and mu from a model folder's policy.pt2 (torch.export programs, written by
`trainer export`), compiled by AOTInductor for the machine they run on, and cached.

A compiled program is machine code for one CPU and one torch, so none is shipped: each is built on the host at
first use and kept under the cache folder (AGENTNET_CACHE, else ~/.cache/agentnet/compiled), in a folder named
by the hash of everything it depends on: policy.pt2's bytes, the program, torch's version, the CPU (model and
feature flags), the C++ compiler's version and the compile settings. Another torch or another CPU therefore
looks in another folder and compiles its own. Processes that need the same program at once wait on one lock,
and one of them compiles.

    model = load_model("models/fov360-w1", backend="compiled")  # compiles what is not built yet, at prepare()
    model.prepare(15)                                             # for teams of up to 15, now, not mid-game
    model = load_model("models/fov360-w1")                       # auto: never compiles; built programs, else
    model.prepare(15)                                             # TorchScript (`agentnet compile` builds them)

The scan's mu is one program per bucket of S intruder and S message slots (manifest "programs"): a call is
padded to the smallest bucket that holds it and the team size given to prepare(), masked slots being
ignored, so one team plays one program whatever each agent sees. A call larger than every bucket, a folder
without policy.pt2, a host without a C++ compiler, or (auto) a program not built yet runs TorchScript, and
says so once.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path

import torch

log = logging.getLogger("agentnet.compiled")

BACKENDS = ("auto", "compiled", "torchscript")
FORMAT = 1  # of the cache's folders; bump when what goes into a compiled program changes


def cache_root() -> Path:
    if env := os.environ.get("AGENTNET_CACHE"):
        return Path(env).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME", "~/.cache")).expanduser() / "agentnet" / "compiled"


def cpu_id() -> str:
    """What the generated code may depend on: the architecture, the CPU's model and its feature flags."""
    model, flags = "", ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, val = line.partition(":")
            if key.strip() == "model name" and not model:
                model = val.strip()
            elif key.strip() in ("flags", "Features") and not flags:
                flags = " ".join(sorted(val.split()))
    return f"{platform.machine()} | {model} | {flags}"


def compiler() -> str | None:
    """The C++ compiler AOTInductor will call (its CXX rule), or None."""
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and (path := shutil.which(name)):
            return path
    return None


def compiler_version(cxx: str) -> str:
    try:
        out = subprocess.run([cxx, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.splitlines()[0] if out else "unknown"


def tuned() -> bool:
    """Whether compiles pick each matrix product's kernel by timing the candidates (AGENTNET_COMPILE_TUNE, on
    by default): about 15 % faster programs, about 4 s more compile time per distinct product shape."""
    return os.environ.get("AGENTNET_COMPILE_TUNE", "1") != "0"


def cache_key(pt2: Path, program: str, cxx: str, tune: bool) -> dict:
    """Everything a compiled program depends on, and its hash (the cache folder's name)."""
    parts = {"format": FORMAT, "policy_sha256": hashlib.sha256(pt2.read_bytes()).hexdigest(), "program": program,
             "torch": torch.__version__, "cpu": cpu_id(), "compiler": compiler_version(cxx), "tune": tune,
             "threads": 1}
    parts["key"] = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:32]
    return parts


@contextlib.contextmanager
def _locked(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class NotBuilt(LookupError):
    """A program that is not in the cache, where building it was not asked for (the auto backend)."""


def compile_program(pt2: Path, program: str, cxx: str, tune: bool | None = None, root: Path | None = None,
                    build: bool = True) -> Path:
    """The compiled package of `program` in policy.pt2 `pt2` for this host: from the cache, else compiled now
    (one thread: the agents and the evaluation run on one); with build=False, NotBuilt instead."""
    tune = tuned() if tune is None else tune
    key = cache_key(pt2, program, cxx, tune)
    folder = (root or cache_root()) / key["key"]
    out = folder / f"{program}.pt2"
    if out.is_file():
        return out
    if not build:
        raise NotBuilt(program)
    with _locked(folder.with_suffix(".lock")):
        if out.is_file():  # another process compiled it while this one waited
            return out
        from torch._inductor import aoti_compile_and_package
        from torch._inductor import config as inductor
        from torch.export.pt2_archive._package import load_pt2

        log.warning("compiling %s of %s for this machine (once; cached in %s)", program, pt2.parent, folder)
        t0 = time.monotonic()
        ep = load_pt2(str(pt2)).exported_programs[program]
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # the generated code's parallel loops are sized now, for one thread
        try:
            settings = {"freezing": True, "max_autotune": tune, "max_autotune_gemm_backends": "CPP,ATEN",
                        "cpp.cxx": (None, cxx)}
            with inductor.patch(settings):
                folder.mkdir(parents=True, exist_ok=True)
                tmp = folder / f".{program}.{os.getpid()}.pt2"
                aoti_compile_and_package(ep, package_path=str(tmp))
        finally:
            torch.set_num_threads(threads)
        (folder / "key.json").write_text(json.dumps(key | {"seconds": round(time.monotonic() - t0, 1)}, indent=1))
        tmp.rename(out)
    return out


class Policy:
    """psi and mu of one model folder on the compiled backend, with its TorchScript modules as the fallback for
    what no program covers. Called as the TorchScript modules are (agentnet.model's contract)."""

    def __init__(self, path: Path, manifest: dict, ts_psi, ts_mu, cxx: str, build: bool = True):
        self.path, self.cxx = path, cxx
        self.build = build  # compile what the cache lacks (False: NotBuilt, and the caller runs TorchScript)
        self.ts_psi, self.ts_mu = ts_psi, ts_mu
        spec = manifest["programs"]
        self.pt2 = path / spec["file"]
        self.buckets: list[int] | None = spec["mu"]["buckets"]
        self.n = 0  # the team size prepare() was given: the smallest bucket a call uses
        self.loaded: dict[str, object] = {}
        self.missing: set[str] = set()  # programs found not built (build=False): TorchScript runs those calls
        self.fell_back = False

    def program(self, name: str):
        """The compiled program `name`, as a function of its tensors -> its one output."""
        if name not in self.loaded:
            from torch._inductor import aoti_load_package

            run = aoti_load_package(str(compile_program(self.pt2, name, self.cxx, build=self.build))).loader.run
            # Its runner itself: the package's __call__ parses its input and output specs on every call, about
            # 80 us of a 300-us mu at 15 v 15.
            self.loaded[name] = lambda *x, run=run: run(list(x))[0]
        return self.loaded[name]

    def has(self, name: str) -> bool:
        """Whether program `name` can run here now: loaded, or in the cache (or compiled now, where this builds)."""
        if name in self.missing:
            return False
        try:
            self.program(name)
        except NotBuilt:
            self.missing.add(name)
            self._fall_back(f"{name} is not built for this machine (agentnet compile {self.path} builds it)")
            return False
        return True

    def bucket(self, size: int) -> int | None:
        """The mu bucket for a call with `size` intruder or message slots (None: no program holds it)."""
        if self.buckets is None:
            return 0
        return next((S for S in self.buckets if S >= max(size, self.n)), None)

    def prepare(self, n: int) -> None:
        """Compile (or load) the programs that teams of n play, now; from here on every call runs at least on
        the bucket of n (as a game of n is played whatever each agent sees). NotBuilt where one is not in the
        cache and this policy does not build."""
        self.n = n
        self.program("psi")
        if (S := self.bucket(n)) is not None:
            self.program(f"mu_{S}" if S else "mu")
        else:
            self._fall_back(f"no mu program holds {n} agents (largest bucket {self.buckets[-1]})")

    def _fall_back(self, why: str) -> None:
        if not self.fell_back:
            self.fell_back = True
            log.warning("%s: %s; those calls run TorchScript", self.path, why)

    def psi(self, own: torch.Tensor, intr: torch.Tensor, seen: torch.Tensor, *heard: torch.Tensor) -> torch.Tensor:
        """psi, of any number of intruders and (a relay) messages: none is one masked slot (exactly the same)."""
        if intr.shape[1] == 0:
            intr, seen = intr.new_zeros(own.shape[0], 1, 2), seen.new_zeros(own.shape[0], 1)
        if not self.has("psi"):
            return self.ts_psi(own, intr, seen, *heard)
        if heard and heard[0].shape[1] == 0:
            heard = (heard[0].new_zeros(own.shape[0], 1, heard[0].shape[2]), heard[1].new_zeros(own.shape[0], 1))
        return self.program("psi")(own.contiguous(), intr.contiguous(), seen.contiguous(),
                                   *(h.contiguous() for h in heard))

    def mu(self, own: torch.Tensor, intr: torch.Tensor, seen: torch.Tensor, msgs: torch.Tensor,
           msg_mask: torch.Tensor) -> torch.Tensor:
        K, M, J = own.shape[0], intr.shape[1], msgs.shape[1]
        S = self.bucket(max(M, J if msgs.shape[2] else 0))
        if S is None:
            self._fall_back(f"a call with {M} intruder and {J} message slots is larger than every mu program")
            return self.ts_mu(own, intr, seen, msgs, msg_mask)
        if not self.has(f"mu_{S}" if S else "mu"):
            return self.ts_mu(own, intr, seen, msgs, msg_mask)
        if S == 0:  # one program of any shape (Deep-Sets)
            return self.program("mu")(own, intr, seen, msgs, msg_mask)
        if M < S:  # masked slots: ignored by mu, and zero items leave the scan's states at zero
            intr = torch.cat([intr, intr.new_zeros(K, S - M, 2)], 1)
            seen = torch.cat([seen, seen.new_zeros(K, S - M)], 1)
        if msgs.shape[2] and J < S:
            msgs = torch.cat([msgs, msgs.new_zeros(K, S - J, msgs.shape[2])], 1)
            msg_mask = torch.cat([msg_mask, msg_mask.new_zeros(K, S - J)], 1)
        return self.program(f"mu_{S}")(own, intr.contiguous(), seen.contiguous(), msgs.contiguous(),
                                       msg_mask.contiguous())


def why_not(path: Path, manifest: dict) -> str | None:
    """Why the folder cannot run compiled on this host, or None when it can."""
    if "programs" not in manifest or not (path / manifest["programs"]["file"]).is_file():
        return "it has no policy.pt2 (re-export it with `trainer export` to add one)"
    if manifest["programs"].get("torch") != torch.__version__:
        return (f"its policy.pt2 was exported by torch {manifest['programs'].get('torch')}, this is "
                f"{torch.__version__} (re-export it)")
    if compiler() is None:
        return "no C++ compiler (g++, c++ or clang++, or CXX) is on this host"
    return None
