"""Mutation testing of the core maths and bookkeeping with mutmut: does the default suite catch a
small planted bug in each of them?

    pip install -e '.[mutation]'
    python tests/mutation.py                   # every target below; scores per target at the end
    python tests/mutation.py losses replay     # some targets
    python tests/mutation.py --list            # the targets, their functions and their tests

mutmut derives a module's import name from its file path, and this repository installs its
folders under one import root (`learners/` is `afterstate_rl.learners`), so the run happens in a
staged copy (`--work`, default /tmp/afterstate-mutation) laid out by import name:
`src/afterstate_rl/{learners,distributed,envs}` (afterstate_rl/ with its run/ and replay/). Each mutant is a forked pytest run of the
target's default-suite test files that reach the mutated function (the Ray-backed ones are
skipped: their actors run in processes of their own, where no mutant is switched on). A timeout
counts as killed (the suite would hang, which CI reports). The score counts killed
mutants among those not judged equivalent (EQUIVALENT below, each with the reason); BENCHMARKS.md
records the scores.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# The staged tree: top-level folder of this repository -> its place under src/ (its import name).
PACKAGES = {"afterstate_rl": "afterstate_rl", "learners": "afterstate_rl/learners",
            "distributed": "afterstate_rl/distributed", "envs": "afterstate_rl/envs"}


@dataclass(frozen=True)
class Target:
    """What is mutated (a file, optionally only some functions: fnmatch patterns of mutmut's
    mangled names, `x_name` for a function, `xǁClassǁname` for a method) and which test files
    of the default suite are run against it."""

    file: str  # repository path
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ("*",)

    @property
    def module(self) -> str:
        top, _, rest = self.file.partition("/")
        return ".".join([PACKAGES[top].replace("/", "."), *Path(rest).with_suffix("").parts])

    @property
    def staged(self) -> str:
        top, _, rest = self.file.partition("/")
        return f"src/{PACKAGES[top]}/{rest}"


TARGETS = {
    "losses": Target("learners/losses.py", ("tests/learners/test_losses.py", "tests/learners/test_mbpo.py", "tests/learners/test_learner_rules.py")),
    "rules": Target("learners/policy_learner.py", ("tests/learners/test_losses.py", "tests/learners/test_learner_rules.py"),
                    ("*SACRule*", "*DeterministicRule*", "*QValue*", "*AfterstateValue*", "*PolicyLearner*td_target*",
                     "*PolicyLearner*actor_loss*", "*PolicyLearner*_update*", "*make_rule*")),
    # Each algorithm's rule factory (its spec's `rule`): which rule, with which noise, delay and heads.
    **{f"{a}_rule": Target(f"learners/algorithms/{a}.py", ("tests/learners/test_losses.py", "tests/learners/test_learner_rules.py"), (f"x_{a}_rule*",))
       for a in ("sac", "td3", "ddpg")},
    "dqn": Target("learners/candidate_learner.py", ("tests/envs/test_recsim.py", "tests/learners/test_learner_rules.py"),
                  ("*CandidateLearner*td_target*", "*CandidateLearner*predicted*", "*CandidateLearner*epsilon*",
                   "*AfterstateScorer*", "*DQNScorer*", "x_split*", "x_pairs*")),
    "replay": Target("afterstate_rl/replay/buffer.py", ("tests/replay/test_replay.py",),
                     ("*ReplayBuffer*add*", "*ReplayBuffer*sample_rows*", "*ReplayBuffer*contents*", "*ReplayBuffer*_write*",
                      "*ReplayBuffer*load*", "*ReplayBuffer*same_contents*")),
    "rate_limiter": Target("afterstate_rl/replay/rate_limiter.py", ("tests/replay/test_rate_limiter.py",)),
    "replay_log": Target("afterstate_rl/replay/log.py", ("tests/replay/test_replay_log.py",)),
    # The replay's shards: how a run is split over them and how a batch is drawn across them (the pure part; its Ray tests are skipped here).
    "replay_shards": Target("distributed/replay_shards.py", ("tests/distributed/test_replay_shards.py",),
                            ("x__split*", "x_replay_shards*", "x_shard_counts*", "x_interleave*", "x_merge_stats*", "xǁShardǁ*")),
    "report": Target("afterstate_rl/report.py", ("tests/test_report.py",),
                     ("x_read_evaluations*", "x_load_run*", "x_collect_runs*", "x__keep_one_task_per_row*",
                      "x__drop_duplicate_seeds*", "x_build_table*", "*Cell*", "*Run*final*", "x_mean_band*",
                      "x_learning_curve*", "x__budget_rows*")),
}

# Surviving mutants judged equivalent (no behaviour can tell them from the original), by name.
_M = "afterstate_rl.learners."
_D = "afterstate_rl.replay."
_A = "afterstate_rl."
_ALL_SAME_SHAPE = "every member has the same (B, D): summing a mean over all members equals summing the members' means"
_INT64 = "NumPy's default integer (and float) dtype is the one given, on the 64-bit platforms the project runs on"
_NEGATIVE = "NumPy infers a dimension given as any negative number, not only -1"
_ZERO_TERM = "a deterministic rule's term is alpha * log pi with alpha = 0 and log pi = 0: a 1 in either is multiplied by 0"
_GRADS = "gradients zeroed instead of freed: the same update"
_COPY = "the slice assignment into the typed ring copies and casts whatever this call returns"
EQUIVALENT: dict[str, str] = {
    f"{_M}losses.x_gaussian_ensemble_nll__mutmut_2": _ALL_SAME_SHAPE,
    f"{_M}losses.x_gaussian_ensemble_nll__mutmut_11": _ALL_SAME_SHAPE,
    f"{_M}algorithms.ddpg.x_ddpg_rule__mutmut_3": "DDPG's target noise None or 0.0: both falsy, no noise is drawn",
    f"{_M}policy_learner.xǁAfterstateValueǁimagine__mutmut_28": "f_rew without AR is multiplied by reward_in_actor = 0",
    f"{_M}policy_learner.xǁDeterministicRuleǁ__init____mutmut_6": "targets are computed under no_grad: the target actor's requires_grad is never read",
    f"{_M}policy_learner.xǁDeterministicRuleǁactor_action__mutmut_8": _ZERO_TERM,
    f"{_M}policy_learner.xǁDeterministicRuleǁalpha__mutmut_1": _ZERO_TERM,
    f"{_M}policy_learner.xǁDeterministicRuleǁnext_action__mutmut_16": "the smoothing noise is symmetric: μ′ − ε and μ′ + ε have one distribution",
    f"{_M}policy_learner.xǁPolicyLearnerǁ_update__mutmut_9": _GRADS,
    f"{_M}policy_learner.xǁPolicyLearnerǁ_update__mutmut_10": _GRADS,
    f"{_M}policy_learner.xǁPolicyLearnerǁ_update__mutmut_20": _GRADS,
    f"{_M}policy_learner.xǁPolicyLearnerǁ_update__mutmut_21": _GRADS,
    f"{_M}policy_learner.xǁSACRuleǁ__init____mutmut_3": "log α's gradient is set directly and Adam steps it whatever requires_grad says",
    f"{_M}candidate_learner.xǁCandidateLearnerǁpredicted__mutmut_17": "latent is overwritten before it is read",
    f"{_D}buffer.xǁReplayBufferǁ_write__mutmut_6": _NEGATIVE,
    f"{_D}buffer.xǁReplayBufferǁ_write__mutmut_10": _INT64,
    f"{_D}buffer.xǁReplayBufferǁ_write__mutmut_12": _INT64,
    f"{_D}buffer.xǁReplayBufferǁadd__mutmut_11": "a chunk of exactly capacity rows: slicing its last capacity rows keeps them all",
    f"{_D}buffer.xǁReplayBufferǁadd__mutmut_27": "first == n: the second slice written is empty",
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_4": "pa.memory_map's default mode is 'r'",
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_50": _COPY,
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_51": _COPY,
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_53": _COPY,
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_54": "numeric Arrow arrays without nulls convert to NumPy without a copy either way",
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_55": "numeric Arrow arrays without nulls convert to NumPy without a copy either way",
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_56": _COPY,
    f"{_D}buffer.xǁReplayBufferǁload__mutmut_58": _NEGATIVE,
    f"{_D}buffer.xǁReplayBufferǁsample_rows__mutmut_14": "rng.integers(n) draws exactly what rng.integers(0, n) draws",
    f"{_D}log.x__from_batch__mutmut_14": "the data buffer of a one-value binary array read back holds exactly that value's bytes",
    f"{_D}log.x__to_batch__mutmut_20": _INT64,
    f"{_D}log.x__to_batch__mutmut_22": _INT64,
    f"{_D}log.xǁReplayLogǁ__init____mutmut_10": "_sink is read only while _writer is set",
    f"{_D}log.xǁReplayLogǁprune__mutmut_8": "a listed segment is there when it is unlinked: one replay writes its log",
    f"{_D}log.xǁReplayLogǁprune__mutmut_9": "a listed segment is there when it is unlinked: one replay writes its log",
    f"{_D}log.xǁSourcesǁapplied__mutmut_36": "epochs are >= 0: max(default, epoch) is the epoch for any default below 0",
    f"{_D}log.xǁSourcesǁis_new__mutmut_7": "seqs are >= 0: seq > default holds for any default below 0",
    f"{_A}report.x_read_evaluations__mutmut_32": _INT64,
    f"{_A}report.x_read_evaluations__mutmut_34": _INT64,
    f"{_A}report.x_read_evaluations__mutmut_37": _INT64,
    f"{_A}report.x_read_evaluations__mutmut_39": _INT64,
    f"{_A}distributed.replay_shards.x_interleave__mutmut_9": "argsort's default axis is the last, axis 1 of a (batches, rows) array",
    f"{_A}distributed.replay_shards.x_merge_stats__mutmut_34": "every shard of a run has the same consumers: shard 1's names are shard 0's",
    f"{_A}distributed.replay_shards.x_shard_counts__mutmut_3": "integer sizes divided by their sum are the same float shares",
    f"{_A}distributed.replay_shards.x_shard_counts__mutmut_5": "integer sizes divided by their sum are the same float shares",
}


def stage(work: Path) -> None:
    """A fresh staged copy of the package (by import name), the tests, configs and pyproject."""
    if work.exists():
        shutil.rmtree(work)
    for top, place in PACKAGES.items():
        shutil.copytree(REPO / top, work / "src" / place, ignore=shutil.ignore_patterns("__pycache__"), dirs_exist_ok=True)
    shutil.copytree(REPO / "tests", work / "tests", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "configs", work / "configs")
    # Present before mutmut starts, so that PYTHONPATH's entry for it is not cached as missing.
    (work / "mutants" / "src").mkdir(parents=True)


def write_config(work: Path, targets: list[Target]) -> None:
    tests = sorted({t for target in targets for t in target.tests if (REPO / t).is_file()})
    lines = ["[tool.mutmut]", 'source_paths = ["src"]',
             f"only_mutate = {json.dumps([t.staged for t in targets])}",
             f"pytest_add_cli_args_test_selection = {json.dumps(tests)}",
             'also_copy = ["configs"]',
             'pytest_add_cli_args = ["-p", "no:cacheprovider", "-q", "-x"]',
             "timeout_multiplier = 5.0", "",
             "[tool.pytest.ini_options]", 'testpaths = ["tests"]',
             'markers = ["slow: long learning or cluster runs, excluded by default (run with -m slow)"]',
             "addopts = \"-m 'not slow'\""]
    (work / "pyproject.toml").write_text("\n".join(lines) + "\n")


def scores(work: Path, chosen: dict[str, Target]) -> dict[str, dict]:
    """Per target: killed, survived (named), equivalent, other (no tests, timeout...), score."""
    out = {}
    for name, target in chosen.items():
        meta = work / "mutants" / (target.staged + ".meta")
        codes = json.loads(meta.read_text())["exit_code_by_key"] if meta.is_file() else {}
        prefix = target.module + "."
        mine = {k: c for k, c in codes.items()
                if any(fnmatch.fnmatch(k.removeprefix(prefix).partition("__mutmut_")[0], f) for f in target.functions)}
        killed = [k for k, c in mine.items() if c in (1, 3, 36, -24, 24, 152, 255)]  # a timeout is a kill (an infinite loop)
        survived = [k for k, c in mine.items() if c == 0 and k not in EQUIVALENT]
        equivalent = [k for k, c in mine.items() if c == 0 and k in EQUIVALENT]
        other = {k: c for k, c in mine.items() if k not in killed and c != 0}
        judged = len(killed) + len(survived) + len(other)
        out[name] = {"file": target.file, "mutants": len(mine), "killed": len(killed), "survived": sorted(survived),
                     "equivalent": sorted(equivalent), "other": other,
                     "score": round(len(killed) / judged, 4) if judged else None}
    return out


TIMEOUT_CODES = (-24, 24, 152)  # mutmut's CPU-time limit (SIGXCPU)
RECHECK_LIMIT_S = 600


def recheck_timeouts(work: Path, chosen: dict[str, Target], env: dict[str, str]) -> None:
    """mutmut's time limit is a multiple of its estimate of the covering tests' duration, which
    for a small function can be a fraction of the target's test files: a mutant that passes them
    all then reads as a timeout. Each timed-out mutant runs its target's tests again, alone, with
    RECHECK_LIMIT_S; the result replaces the timeout (a failure: killed, 1; all pass: survived, 0;
    still running at the limit: a real hang, left a timeout and counted killed)."""
    for target in chosen.values():
        meta = work / "mutants" / (target.staged + ".meta")
        if not meta.is_file():
            continue
        data = json.loads(meta.read_text())
        codes = data["exit_code_by_key"]
        for key in [k for k, c in codes.items() if c in TIMEOUT_CODES and k.startswith(target.module + ".")]:
            tests = [t for t in target.tests if (REPO / t).is_file()]
            try:
                done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=work / "mutants",
                                      env={**env, "MUTANT_UNDER_TEST": key}, capture_output=True, timeout=RECHECK_LIMIT_S)
            except subprocess.TimeoutExpired:
                continue
            codes[key] = 0 if done.returncode == 0 else 1
            print(f"timeout re-run alone: {key}: {'survived' if done.returncode == 0 else 'killed'}")
        meta.write_text(json.dumps(data))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("targets", nargs="*", help=f"targets to mutate (default: all): {', '.join(TARGETS)}")
    parser.add_argument("--work", default="/tmp/afterstate-mutation", help="the staged copy (recreated)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 2, help="mutants tested at once")
    parser.add_argument("--out", help="write the scores as JSON here too")
    parser.add_argument("--list", action="store_true", help="print the targets and exit")
    args = parser.parse_args(argv)
    unknown = [t for t in args.targets if t not in TARGETS]
    if unknown:
        parser.error(f"unknown target(s) {', '.join(unknown)}; known: {', '.join(TARGETS)}")
    chosen = {n: TARGETS[n] for n in (args.targets or TARGETS)}
    if args.list:
        for name, t in chosen.items():
            print(f"{name}: {t.file} [{', '.join(t.functions)}] <- {', '.join(t.tests)}")
        return 0
    if shutil.which("mutmut") is None and not (Path(sys.executable).parent / "mutmut").is_file():
        print("mutmut is not installed: pip install -e '.[mutation]'", file=sys.stderr)
        return 2
    work = Path(args.work).resolve()
    stage(work)
    write_config(work, list(chosen.values()))
    globs = [f"{t.module}.{f}__mutmut_*" if f != "*" else f"{t.module}.*" for t in chosen.values() for f in t.functions]
    # Subprocesses import the mutants too; Ray-backed tests are skipped (conftest.ray_local).
    env = {**os.environ, "PYTHONPATH": str(work / "mutants" / "src"), "AFTERSTATE_MUTATION": "1"}
    mutmut = shutil.which("mutmut") or str(Path(sys.executable).parent / "mutmut")
    rc = subprocess.call([mutmut, "run", "--max-children", str(args.jobs), *globs], cwd=work, env=env)
    recheck_timeouts(work, chosen, env)
    result = scores(work, chosen)
    for name, s in result.items():
        score = "n/a" if s["score"] is None else f"{100 * s['score']:.1f}%"
        print(f"{name:13s} {s['file']:32s} mutants {s['mutants']:4d}  killed {s['killed']:4d}  survived {len(s['survived']):3d}"
              f"  equivalent {len(s['equivalent']):3d}  other {len(s['other']):3d}  score {score}")
        for k in s["survived"]:
            print(f"    survived: {k}")
        for k, code in s["other"].items():
            print(f"    {code}: {k}")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return rc


if __name__ == "__main__":
    sys.exit(main())
