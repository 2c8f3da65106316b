"""Processes that die with their owner: env workers and ViZDoom engines.

ViZDoom runs its engine as a separate process, started from a thread of the process that
calls ``DoomGame.init()``. When that owner is killed (SIGKILL; SIGTERM's default action; a
daemon worker terminated by ``multiprocessing`` at exit) nothing tells the engine, which
lives on and keeps the owner's stdout open (so ``alp ... | tail`` never ends).

Linux's ``prctl(PR_SET_PDEATHSIG, sig)`` asks the kernel to send ``sig`` to a process when
the thread that created it ends; the setting survives ``execve``. Worker processes set it
on themselves (:func:`die_with_parent`). The engine is started through a small launcher
(``DoomGame.set_vizdoom_path``) that sets it and then execs the real engine binary with
the same arguments, so the engine itself is unchanged. ViZDoom's launching thread waits
for the engine as long as it runs, so the signal comes exactly when the owner goes.

The launcher also starts the engine in its own working directory (``bind_engine``'s
``home``): the engine creates its user folder ``./_vizdoom/`` relative to its working
directory, with no option to put it elsewhere, and would otherwise litter the user's.

The kernel ties the signal to the creating *thread*: a vector env made by a thread that
ends while the env is still in use (by another thread) would lose its workers. alp makes
its envs in the thread that uses them.

Elsewhere than Linux both are no-ops (the engine is started directly, as before).
"""
from __future__ import annotations

import hashlib
import os
import shlex
import signal
import sys
import tempfile
from pathlib import Path

PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
OWNER_ENV = "ALP_ENGINE_OWNER"  # pid of the process that starts an engine, checked by the launcher
HOME_ENV = "ALP_ENGINE_HOME"  # the engine's working directory, entered by the launcher

# Run by the launcher: ask for SIGKILL when the parent goes, give up if it is already gone
# (it died between fork and prctl), enter the engine's home, then become the engine.
_LAUNCH_CODE = """\
import ctypes, os, signal, sys
ctypes.CDLL(None).prctl({pdeathsig}, int(signal.SIGKILL), 0, 0, 0)
owner = os.environ.get({owner_env!r})
if owner and os.getppid() != int(owner):
    sys.exit(1)
home = os.environ.get({home_env!r})
if home and os.path.isdir(home):
    os.chdir(home)
os.execv({engine!r}, [{engine!r}] + sys.argv[1:])
"""


def supported() -> bool:
    return sys.platform.startswith("linux")


def die_with_parent(sig: int = signal.SIGKILL) -> bool:
    """Have the kernel send ``sig`` to this process when its parent (thread) ends.

    Returns False where that is not available (not Linux), True otherwise."""
    if not supported():
        return False
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return False
    return True


def _real_engine() -> str:
    import vizdoom as vzd

    return os.path.join(os.path.dirname(vzd.__file__), "vizdoom")


_launcher: str | None = None


def engine_launcher() -> str | None:
    """Path of an executable that starts the ViZDoom engine bound to its owner's life.

    Written once per (python, engine) pair into the temp dir (a private folder per user),
    atomically; None where the platform cannot bind lifetimes or the engine is missing."""
    global _launcher
    if _launcher is not None or not supported():
        return _launcher
    engine = _real_engine()
    if not os.path.isfile(engine):
        return None
    code = _LAUNCH_CODE.format(pdeathsig=PR_SET_PDEATHSIG, owner_env=OWNER_ENV, home_env=HOME_ENV, engine=engine)
    # /bin/sh, then python: a shebang line cannot hold a long or spaced interpreter path.
    script = f"#!/bin/sh\nexec {shlex.quote(sys.executable)} -S -c {shlex.quote(code)} \"$@\"\n"
    digest = hashlib.sha256(script.encode()).hexdigest()[:12]
    folder = _exec_folder()
    if folder is None:
        return None
    path = folder / f"vizdoom-launcher-{digest}"
    if not path.is_file():
        from alp.fileio import atomic_path

        with atomic_path(path, unique=True) as tmp:  # owners start at once: each writes its own
            tmp.write_text(script)
            tmp.chmod(0o755)
    _launcher = str(path)
    return _launcher


def _exec_folder() -> Path | None:
    """A private folder whose files may be executed: the temp dir's, else one in ~/.cache
    (a temp dir may be mounted noexec); None if neither will do."""
    for base in (Path(tempfile.gettempdir()), Path.home() / ".cache"):
        folder = base / f"alp-{os.getuid()}"
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            if not os.statvfs(folder).f_flag & os.ST_NOEXEC:
                return folder
        except OSError:
            continue
    return None


def bind_engine(game, home: str | os.PathLike | None = None) -> bool:
    """Make the engine that ``game.init()`` will start die with this process and, if ``home``
    (an absolute path) is given, run in that working directory. Returns False where there is
    no launcher (the engine then starts directly, in this process's working directory)."""
    launcher = engine_launcher()
    if launcher is None:
        return False
    os.environ[OWNER_ENV] = str(os.getpid())
    if home is not None:
        os.environ[HOME_ENV] = os.fspath(home)
    else:
        os.environ.pop(HOME_ENV, None)
    game.set_vizdoom_path(launcher)
    return True
