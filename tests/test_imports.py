"""Stage 2 needs no simulator: its modules import with ViZDoom unimportable."""
import subprocess
import sys

STAGE2 = ("alp.data.coco", "alp.downstream.detection", "alp.downstream.depth", "alp.downstream.probe", "alp.downstream.loop",
          "alp.downstream.api", "alp.eval.show")


def test_stage2_modules_import_without_vizdoom():
    code = ("import sys, importlib; sys.modules['vizdoom'] = None\n"
            f"for m in {STAGE2!r}: importlib.import_module(m)\n"
            "assert 'alp.envs.doom_env' not in sys.modules\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_the_control_fails_without_vizdoom():
    """The blocking works: the simulator backend itself does not import."""
    code = "import sys; sys.modules['vizdoom'] = None\nimport alp.envs.doom_env\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "vizdoom" in r.stderr


def test_the_cli_parser_builds_without_torch():
    """`alp --help` and argument errors come in a fraction of a second: building the parser
    imports neither torch (~2-3 CPU-s) nor the simulator."""
    code = ("import sys\nfrom alp.cli import build_parser\nbuild_parser()\n"
            "heavy = [m for m in ('torch', 'torchvision', 'vizdoom') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
