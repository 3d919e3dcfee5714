"""How a `gs` process starts its run and ends: the start-up's objects out of the collector's sight
during `gs sim`'s run, and the end of the command without the interpreter's teardown, but with
everything the interpreter would do first (threads joined, atexit handlers, streams flushed)."""

import gc
import os
import subprocess
import sys
import textwrap

import pytest

from groundstation.apps.cli import _start_up_frozen


def test_the_start_up_is_frozen_during_the_run_and_unfrozen_after_it():
    keep = [[i] for i in range(1000)]
    seen = []
    out = _start_up_frozen(lambda x: seen.append(gc.get_freeze_count()) or x, 7)
    assert out == 7 and seen[0] >= len(keep)
    assert gc.get_freeze_count() == 0  # a process running more runs collects them again


def test_the_gs_command_ends_with_mains_code_after_its_threads_atexit_and_output():
    prog = textwrap.dedent(
        """
        import atexit, sys, threading, time
        from groundstation.apps import cli
        class Teardown:
            def __del__(self):
                print("torn down")
        cycle = [Teardown()]
        cycle.append(cycle)  # freed only by the interpreter's teardown, which the command skips
        atexit.register(lambda: print("atexit ran", flush=False))
        threading.Thread(target=lambda: (time.sleep(0.05), print("thread done"))).start()
        from concurrent.futures import ThreadPoolExecutor
        open_pool = ThreadPoolExecutor(2)  # never shut down: its workers must not hold the end
        open_pool.submit(time.sleep, 0.01).result()
        cli.main = lambda: (print("main", end=" "), sys.stderr.write("err"), 3)[-1]
        cli.entry()
        print("never")
        """
    )
    # stdout a pipe (block-buffered): what is still in the buffer must be written
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    p = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=20, env=env)
    assert p.returncode == 3, p.stderr
    assert p.stdout == "main thread done\natexit ran\n"  # not "never", not "torn down"
    assert p.stderr == "err"


def test_under_a_profiler_the_gs_command_ends_the_usual_way_so_the_profile_is_written(tmp_path):
    prog = "from groundstation.apps import cli\ncli.main = lambda: 0\ncli.entry()\n"
    (tmp_path / "prog.py").write_text(prog)
    out = tmp_path / "prof.out"
    p = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(out), str(tmp_path / "prog.py")], timeout=30)
    assert p.returncode == 0 and out.stat().st_size > 0


def test_the_cli_and_the_figure_process_import_without_numpy_pydantic_or_mcap():
    # gs sim starts its figure child first: whatever the cli imports delays the child's start
    prog = (
        "import sys\n"
        "import groundstation.apps.cli, groundstation.analysis.figure_process\n"
        "print(sorted(m for m in ('numpy', 'pydantic', 'mcap', 'matplotlib') if m in sys.modules))\n"
    )
    p = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=60)
    assert p.stdout.strip() == "[]", p.stderr


def test_loading_a_config_imports_no_pydantic():
    # the config's schema is checked by groundstation/config/rules.py: pydantic cost ~0.3 s of every start
    prog = (
        "import sys\n"
        "from groundstation.config import load_config\n"
        "load_config('matlab-s2', overrides=['controller.a=auto'])\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pydantic', 'pydantic_core', 'annotated_types')))\n"
    )
    p = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, timeout=60)
    assert p.stdout.strip() == "[]", p.stderr


@pytest.mark.slow  # a whole gs sim run (~1 s)
def test_a_whole_gs_sim_run_and_its_children_import_no_pydantic(tmp_path):
    # a `pydantic` ahead of the installed one on every process's path notes who imports it
    stub = tmp_path / "stub"
    stub.mkdir()
    mark = tmp_path / "imported"
    (stub / "pydantic.py").write_text(
        f"import os, pathlib\npathlib.Path({str(mark)!r}).write_text(str(os.getpid()))\nraise ImportError('no pydantic')\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(stub), *os.environ.get("PYTHONPATH", "").split(os.pathsep)]),
    }
    cmd = [sys.executable, "-m", "groundstation.apps.cli", "sim", "--scenario", "matlab-s2", "--duration", "1"]
    p = subprocess.run(
        [*cmd, "--quiet", "--out", str(tmp_path / "run")], capture_output=True, text=True, env=env, timeout=120
    )
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "run" / "summary.json").is_file()
    assert not mark.exists(), f"process {mark.read_text()} imported pydantic"
