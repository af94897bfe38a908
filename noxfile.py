"""Test sessions. `nox -s tests` is the README's test command (and CI's).

    nox -s lint             ruff, and pyright (basic) over qdffdt_bench/
    nox -s unit             tests/unit alone: the package's own functions, no training run, no CLI (< 1 min)
    nox -s tests            every test but the long end-to-end ones (tests/unit, tests/e2e, tests/<suite>):
                            the README's test command
    nox -s slow             the long end-to-end tests (pytest -m slow; CI runs them after `tests`)
    nox -s kernels          the tests that compare two computations of floats (pytest -m kernels), again with
                            torch's CPU kernels capped one and two levels below this machine's own (CI runs it)
    nox -s "domain(toy)"    one domain's tests (pytest -m toy)
    nox -s parity           our dt against d3rlpy's DecisionTransformer on the same data (its own venv, made on
                            first use): one task's table in docs/results/parity/<task>/ (hopper-medium-replay
                            by default, about 2.3 hours on 2 cores; `-- --tasks walker2d-medium-replay`)
    nox -s bench            the speed benchmarks (prints numbers and ratios; never a test): the core step and
                            inference, d3rlpy's DT beside our step (its own venv, made on first use),
                            evaluation throughput per suite, scale and memory

`nox --no-venv -s …` runs the sessions in the environment it is called from, which must already hold
`pip install -e ".[dev]"` (the README's test command: one install, not a second one per session). Sessions that
need an environment of their own (`domain(…)`: one extra only; the d3rlpy peer of `bench` and `parity`) still
make theirs beside.
"""

import os
from pathlib import Path

import nox

nox.options.reuse_venv = "yes"
nox.options.sessions = ["lint", "tests"]

# The CPU wheel of torch must be installed before the project: a bare `torch` requirement
# otherwise resolves to a multi-GB CUDA build.
TORCH = "torch==2.13.0"
DOMAINS = ["toy", "maze2d", "mujoco", "atari", "antmaze", "kitchen", "adroit"]
DOMAIN_EXTRAS = {"toy": [], "maze2d": ["maze"], "mujoco": ["mujoco"], "atari": ["atari"], "antmaze": ["maze"],
                 "kitchen": ["kitchen"], "adroit": ["adroit"]}  # pyproject's per-domain extras
ENV = {"OMP_NUM_THREADS": "1"}  # two 2-thread torch jobs side by side run ~4x slower here
# pytest-xdist: one 1-thread worker per core; a module's tests stay on one worker (--dist loadscope), so a
# module-scoped fixture (a finished toy run, a collected dataset) is still made once. Every worker has its
# own private Minari store (tests/conftest.py). `nox -s tests -- -n 0` runs in one process.
PARALLEL = ("-n", "auto", "--dist", "loadscope")
# The slow session's tests are few and long (AntMaze's six tasks alone ~6.5 min; nine pixel cells of one
# module ~6 min): tests, not modules, are spread (--dist worksteal), at the price of a small fixture twice.
PARALLEL_SLOW = ("-n", "auto", "--dist", "worksteal")


def install(session: nox.Session, extras: str = "test") -> None:
    if session.venv_backend == "none":  # `nox --no-venv`: the calling environment has `.[dev]` (module docstring)
        return
    session.install(TORCH)
    session.install("-e", f".[{extras}]")


# Kernel levels of x86 CPUs, lowest first, as the caps of torch's CPU libraries name them: ATen's vectorised ops
# (ATEN_CPU_CAPABILITY: default, avx2, avx512), oneDNN (ONEDNN_MAX_CPU_ISA) and MKL (MKL_ENABLE_INSTRUCTIONS).
# A matrix product or an elementwise op rounds differently from level to level (issue 43: a test that held on
# an AVX2 EPYC failed on an AVX-512 one), so `kernels` reruns the comparing tests below the machine's level.
KERNEL_LEVELS = [
    ("sse4.2", {"ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "SSE41", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}),
    ("avx", {"ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "AVX", "MKL_ENABLE_INSTRUCTIONS": "AVX"}),
    ("avx2", {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}),
    ("avx512", {"ATEN_CPU_CAPABILITY": "avx512", "ONEDNN_MAX_CPU_ISA": "AVX512_CORE",
                "MKL_ENABLE_INSTRUCTIONS": "AVX512"}),
    ("avx512-bf16", {"ATEN_CPU_CAPABILITY": "avx512", "ONEDNN_MAX_CPU_ISA": "AVX512_CORE_BF16",
                     "MKL_ENABLE_INSTRUCTIONS": "AVX512"}),
    ("amx", {"ATEN_CPU_CAPABILITY": "avx512", "ONEDNN_MAX_CPU_ISA": "AVX512_CORE_AMX",
             "MKL_ENABLE_INSTRUCTIONS": "AVX512"}),
]
LEVEL_FLAGS = [{"sse4_2"}, {"avx"}, {"avx2", "fma"}, {"avx512f", "avx512bw", "avx512vl", "avx512dq"},
               {"avx512_bf16"}, {"amx_tile", "amx_bf16"}]  # /proc/cpuinfo's flags each level needs


def kernel_level() -> int:
    """This machine's kernel level (an index of KERNEL_LEVELS): the highest whose flags /proc/cpuinfo lists, with
    every level below it; lowered to a oneDNN cap already set (a CI run that is itself capped)."""
    try:
        line = next(x for x in Path("/proc/cpuinfo").read_text().splitlines() if x.startswith("flags"))
    except (OSError, StopIteration):
        return 0
    flags, level = set(line.split(":", 1)[1].split()), -1
    while level + 1 < len(LEVEL_FLAGS) and LEVEL_FLAGS[level + 1] <= flags:
        level += 1
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    capped = [i for i, (_, env) in enumerate(KERNEL_LEVELS) if env["ONEDNN_MAX_CPU_ISA"] == cap]
    return min([max(level, 0), *capped])


@nox.session
def lint(session: nox.Session) -> None:
    """ruff over the package, plugins, tests and benchmarks; pyright (basic, pyproject's [tool.pyright]) over the
    package, which needs the project and its dependencies installed to resolve their types."""
    install(session)
    if session.venv_backend != "none":  # `.[dev]` has them
        session.install("ruff", "pyright[nodejs]")
    session.run("ruff", "check", ".")
    session.run("pyright")


@nox.session(default=False)
def unit(session: nox.Session) -> None:
    """The unit tests alone (tests/unit): seconds, for the edit-test loop."""
    install(session)
    session.run("pytest", "-q", "-m", "not slow", "tests/unit", *session.posargs, env=ENV)


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite without the long end-to-end tests (marked ``slow``)."""
    install(session)
    session.run("pytest", "-q", "-m", "not slow", *PARALLEL, *session.posargs, env=ENV)


@nox.session(default=False)
def slow(session: nox.Session) -> None:
    """The long end-to-end tests (e.g. a suite's whole smoke preset through the CLI)."""
    install(session)
    session.run("pytest", "-q", "-m", "slow", *PARALLEL_SLOW, *session.posargs, env=ENV)


@nox.session(default=False)
def kernels(session: nox.Session) -> None:
    """The tests marked ``kernels`` (they compare two computations of floats, exactly where that is exact by
    construction, else to a stated tolerance) with the kernels capped one and two levels below the machine's
    own (`tests` has run them at its own): a test that holds on one kind of CPU only fails here, on whatever
    CPU CI has."""
    install(session)
    level = kernel_level()
    session.log(f"kernel level of this machine: {KERNEL_LEVELS[level][0]}")
    for below in range(level - 1, max(level - 3, -1), -1):
        name, caps = KERNEL_LEVELS[below]
        session.log(f"capped at {name}: {caps}")
        session.run("pytest", "-q", "-m", "kernels and not slow", *PARALLEL, *session.posargs, env={**ENV, **caps})


@nox.session(default=False)
@nox.parametrize("domain", [nox.param(d, id=d) for d in DOMAINS])
def domain(session: nox.Session, domain: str) -> None:
    """One domain's tests (marked with its name), with only that domain's extra installed: the toy runs without
    MuJoCo or ALE, each suite with its own simulator (tests/conftest.py leaves the others' modules out)."""
    install(session, ",".join(["test-base", *DOMAIN_EXTRAS[domain]]))
    session.run("pytest", "-q", "-m", domain, *PARALLEL, *session.posargs, env=ENV)


@nox.session(default=False)
def bench(session: nox.Session) -> None:
    """Every speed and memory figure of issues 18 and 33, each with its target and the ratio measured in the same
    run (run on an idle machine): bench_core (the paper-size step, inference, GFLOP/s against the matmul rate;
    2 threads), bench_peer (d3rlpy 2.8.1's DecisionTransformer interleaved with our step, at the paper's sizes and
    at the cpu preset's; d3rlpy pins gymnasium 1.0.0, so it gets a venv of its own), bench_small (each suite's
    small preset: the training step and the evaluation loop against the code at bench_small.BASELINE, 1 thread),
    bench_eval (evaluation at the paper settings against the pre-issue-18 inference, and where the cpu preset's
    evaluation time goes), bench_frozen (α̂ read from the sampler's table against the alpha network per batch),
    bench_plan (run's printed estimate against the job it describes) and bench_scale (step time against K and
    batch, with the plot; peak memory loading maze2d-large, a 2M-step hopper-medium-expert and a 500k-frame Atari
    set, which must have been collected: `qdffdt-bench collect --suite maze2d --task large`, `--suite mujoco
    --task hopper-medium-expert`, `--suite atari --task breakout`;
    a missing one prints a row saying so)."""
    install(session)
    session.run("python", "benchmarks/bench_core.py", *session.posargs)
    peer = peer_venv(session)
    session.run("python", "benchmarks/bench_peer.py", "--peer-python", str(peer / "bin" / "python"))
    session.run("python", "benchmarks/bench_peer.py", "--peer-python", str(peer / "bin" / "python"), "--sizes", "small",
                "--threads", "1")  # the cpu preset's sizes, as the CPU studies run them
    session.run("python", "benchmarks/bench_small.py")  # issue 33 items 2 and 4: ≥ 2× the baseline's rates
    session.run("python", "benchmarks/bench_eval.py")
    session.run("python", "benchmarks/bench_eval.py", "--preset", "cpu", "--threads", "1")  # and where its time goes
    session.run("python", "benchmarks/bench_frozen.py")  # 1 thread, the small presets: α̂ read from its table
    session.run("python", "benchmarks/bench_plan.py")  # run's printed estimate against the job: within 2×
    session.run("python", "benchmarks/bench_scale.py", "steps", "--plot", "docs/img/step_time_vs_K.png")
    session.run("python", "benchmarks/bench_scale.py", "memory", "maze2d:large", "mujoco:hopper-medium-expert",
                "atari:breakout")


def peer_venv(session: nox.Session) -> Path:
    """d3rlpy 2.8.1 in a venv of its own (it pins gymnasium 1.0.0), beside nox's: made once, then reused."""
    own = session.virtualenv.location  # None under `nox --no-venv`
    peer = (Path(own).parent if own else Path(".nox")) / "d3rlpy-peer"
    if not (peer / "bin" / "python").exists():
        session.run("python", "-m", "venv", str(peer))
        pip = str(peer / "bin" / "pip")
        session.run(pip, "install", "-q", TORCH, external=True)
        session.run(pip, "install", "-q", "d3rlpy==2.8.1", "mujoco==3.3.7", "imageio", external=True)
    return peer


@nox.session(default=False)
def parity(session: nox.Session) -> None:
    """benchmarks/parity.py at its defaults (hopper-medium-replay: the pair and five reference points, 5 seeds,
    3k steps each): the table, curves, commands and run record in docs/results/parity/hopper-medium-replay/;
    extra arguments go to the script (`-- --tasks walker2d-medium-replay` for the other table)."""
    install(session, "test,parity")
    peer = peer_venv(session)
    # two 1-thread runs at a time on a 2-core machine (argparse keeps the last --jobs: posargs can change it)
    session.run("python", "benchmarks/parity.py", "--peer-python", str(peer / "bin" / "python"), "--jobs", "2",
                *session.posargs, env=ENV)
