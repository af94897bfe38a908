"""Test sessions. `nox -s tests` is the README's test command (and CI's).

    nox -s lint             ruff
    nox -s tests            every test but the long end-to-end ones (unit, variant harness, CLI, resume,
                            plugins, domains): the README's test command
    nox -s slow             the long end-to-end tests (pytest -m slow; CI runs them after `tests`)
    nox -s "domain(toy)"    one domain's tests (pytest -m toy)
    nox -s bench            the core benchmark (prints numbers; never a test)
"""

import nox

nox.options.reuse_venv = "yes"
nox.options.sessions = ["lint", "tests"]

# The CPU wheel of torch must be installed before the project: a bare `torch` requirement
# otherwise resolves to a multi-GB CUDA build.
TORCH = "torch==2.13.0"
DOMAINS = ["toy", "maze2d", "mujoco", "atari", "antmaze", "kitchen", "adroit"]
ENV = {"OMP_NUM_THREADS": "1"}  # two 2-thread torch jobs side by side run ~4x slower here


def install(session: nox.Session, extras: str = "test") -> None:
    session.install(TORCH)
    session.install("-e", f".[{extras}]")


@nox.session
def lint(session: nox.Session) -> None:
    """ruff over the package, plugins, tests and benchmarks."""
    session.install("ruff")
    session.run("ruff", "check", ".")


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite without the long end-to-end tests (marked ``slow``)."""
    install(session)
    session.run("pytest", "-q", "-m", "not slow", *session.posargs, env=ENV)


@nox.session(default=False)
def slow(session: nox.Session) -> None:
    """The long end-to-end tests (e.g. a suite's whole smoke preset through the CLI)."""
    install(session)
    session.run("pytest", "-q", "-m", "slow", *session.posargs, env=ENV)


@nox.session(default=False)
@nox.parametrize("domain", [nox.param(d, id=d) for d in DOMAINS])
def domain(session: nox.Session, domain: str) -> None:
    """One domain's tests (marked with its name)."""
    install(session)
    session.run("pytest", "-q", "-m", domain, *session.posargs, env=ENV)


@nox.session(default=False)
def bench(session: nox.Session) -> None:
    """Core speed benchmark at the paper's sizes (2 threads; run on an idle machine)."""
    install(session)
    session.run("python", "benchmarks/bench_core.py", *session.posargs)
