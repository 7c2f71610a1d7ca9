"""Every command of the README, as a new user types it after the set-up, at tiny budgets.

The commands are read from the README itself (its ``bash`` and ``python`` blocks and the first
column of its command table) and run through the README's activation line in a directory
that looks like the repository (links to it), so ``runs/`` and ``reports/`` land there and
not in the checkout. Only the budgets change: fewer frames, fewer games, the smoke budget.
"""
import re
import shlex
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
RECIPE = "itd3_2v2"
TINY = ("trainer.total_frames=1024 trainer.frames_per_batch=256 env.num_envs=8 "
        "trainer.init_random_frames=256 trainer.learning_starts=256 trainer.updates_per_batch=2 "
        "trainer.batch_size=32 algo.hidden=[16,16] eval.episodes=4 eval.num_envs=4 "
        "env.kwargs.max_steps=40 trainer.num_threads=1 trainer.progress=false")


def readme_commands() -> list[tuple[str, str]]:
    """(kind, text): ``shell`` command lines and ``python`` blocks, in README order."""
    text = README.read_text()
    found = []
    for m in re.finditer(r"```(bash|python)\n(.*?)```|^\| `([^`]+)` \|", text,
                         re.DOTALL | re.MULTILINE):
        if m.group(1) == "python":
            found.append((m.start(), "python", m.group(2)))
        elif m.group(1) == "bash":
            for line in m.group(2).splitlines():
                line = re.sub(r"\s+#.*$", "", line).strip()
                if line:
                    found.append((m.start(), "shell", line))
        else:
            found.append((m.start(), "shell", m.group(3)))
    return [(kind, cmd) for _, kind, cmd in found]


def _with_args(cmd: str, extra: str) -> str:
    """``make ... ARGS="a b"`` with ``extra`` appended to ARGS (later keys win)."""
    m = re.search(r'ARGS="([^"]*)"', cmd)
    if m:
        return cmd[: m.start()] + f'ARGS="{m.group(1)} {extra}"' + cmd[m.end():]
    return f'{cmd} ARGS="{extra}"'


def tiny(cmd: str, run_dir: str | None) -> str | None:
    """The command at a tiny budget, placeholders filled; None: not run here."""
    if cmd.startswith("make test"):
        return None  # it is this suite
    if cmd.startswith("python -m benchmarks.peers"):
        return None  # installs a peer's venv from PyPI; test_ladder checks its table
    if cmd.startswith("python -m benchmarks.fingerprint"):
        return None  # 12 minutes, against this machine's reference; test_trainer runs its core
    cmd = cmd.replace("<algo>_<n>v<n>", RECIPE)
    if "<run-id>" in cmd or "<run-dir>" in cmd:
        assert run_dir, f"{cmd!r} needs a run, and no README command before it made one"
        cmd = re.sub(r"runs/<recipe>/<run-id>|<run-dir>", run_dir, cmd)
    if cmd.startswith("make train"):
        return _with_args(cmd, TINY)
    if cmd.startswith("emfac train ") and "--resume" not in cmd:
        return f"{cmd} {TINY}"  # after paper=true: the budget's keys win
    if cmd.startswith("make eval"):
        return _with_args(cmd, "eval.episodes=4")
    if cmd.startswith("emfac eval"):
        return f"{cmd} eval.episodes=4"
    if cmd.startswith("python -m emfac.diagnostics"):
        return f"{cmd} --games 4"
    if cmd.startswith("make bench"):
        return _with_args(cmd, "--only env --batches 1")
    if cmd.startswith("emfac experiment report"):
        return f"{cmd} docs=null figures=null"  # the checkout's docs stay as committed
    if "experiment" in cmd and "--list" not in cmd:
        cmd = cmd.replace("budget=local", "budget=smoke").replace("budget=paper", "budget=smoke")
        if "main_results" in cmd or "rates" in cmd or "runtime" in cmd:
            cmd = _with_args(cmd, "algos=[itd3]") if cmd.startswith("make") else \
                f"{cmd} algos=[itd3]"
    return cmd


def _farm(tmp_path: Path) -> Path:
    """A directory holding links to the repository's files: a checkout with its own outputs."""
    here = tmp_path / "clone"
    here.mkdir()
    for entry in ROOT.iterdir():
        if entry.name not in ("runs", "reports", ".git", ".pytest_cache", ".ruff_cache"):
            (here / entry.name).symlink_to(entry)
    return here


def test_the_readme_lists_what_is_tested():
    kinds = readme_commands()
    commands = [c for k, c in kinds if k == "shell"]
    assert "source .venv/bin/activate" in commands
    assert any(c.startswith("make eval RUN=") for c in commands)
    assert sum(k == "python" for k, _ in kinds) == 1
    assert tiny("make test", None) is None


def test_every_readme_command_works_after_the_set_up(tmp_path):
    here = _farm(tmp_path)
    commands = readme_commands()
    activate = next(c for k, c in commands if c.startswith("source "))
    run_dir, failures, ran = None, [], []
    for kind, cmd in commands:
        if kind == "shell" and cmd == activate:
            continue
        if kind == "python":
            argv, stdin, shown = ["bash", "-c", f"{activate} && python -"], cmd, "python block"
        else:
            line = tiny(cmd, run_dir)
            if line is None:
                continue
            argv, stdin, shown = ["bash", "-c", f"{activate} && {line}"], None, line
        res = subprocess.run(argv, cwd=here, input=stdin, capture_output=True, text=True,
                             timeout=900, check=False)  # a loaded machine is slow, not wrong
        ran.append(shown)
        said = res.stdout + res.stderr
        if res.returncode != 0 or "Traceback" in said:
            failures.append(f"{shown}\n  exit {res.returncode}: {said.strip()[-1500:]}")
        if run_dir is None and (here / "runs").exists():
            made = sorted((here / "runs").glob(f"{RECIPE}/*"))
            run_dir = str(made[0].relative_to(here)) if made else None
    assert not failures, "\n\n".join(failures)
    assert len(ran) >= 12, ran
    assert run_dir and (here / run_dir / "eval_summary.json").exists()
    assert (here / "reports" / "nash_verification").exists()
    assert list((here / "reports" / "figures").glob("*.png"))


def test_tiny_keeps_the_command_and_only_shrinks_it():
    assert tiny("emfac train emfac_20v20 paper=true", None) == \
        f"emfac train emfac_20v20 paper=true {TINY}"
    assert tiny("python -m benchmarks.peers", None) is None
    assert tiny('make train RECIPE=<algo>_<n>v<n> ARGS="seed=3"', None).startswith(
        f'make train RECIPE={RECIPE} ARGS="seed=3 trainer.total_frames=1024')
    assert tiny("emfac eval runs/<recipe>/<run-id> eval.episodes=100", "runs/a/b") == (
        "emfac eval runs/a/b eval.episodes=100 eval.episodes=4")
    assert shlex.split(tiny("emfac experiment main_results budget=local launcher=ray", None)) \
        == ["emfac", "experiment", "main_results", "budget=smoke", "launcher=ray",
            "algos=[itd3]"]
