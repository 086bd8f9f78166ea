"""One entry point to evaluate a policy on either engine (the official protocol) and print its report."""
from __future__ import annotations

ENGINES = ("jax", "cyborg")  # the embedded simulator, the original CybORG


def evaluate(act, engine: str, episodes: int, seed: int, batch: int = 50, record: str = "", red: str = "fsm",
             sees_truth: bool = False) -> dict:
    """The report of ``act(obs, key)`` on ``engine`` (records under ``report["records"]`` when
    ``record``, a label, is given): the same JSON on both engines. ``sees_truth``: ``act(obs,
    truth, key)`` is a ceiling told where red is (``acdzero_jax.evaluation.ceiling_runner`` only)."""
    if engine == "cyborg":
        from acdzero_jax.evaluation.cyborg import evaluate_cyborg

        return evaluate_cyborg(act, episodes, seed, record=record, red=red, sees_truth=sees_truth)
    if engine != "jax":
        raise ValueError(f"unknown engine {engine!r} (one of {ENGINES})")
    from acdzero_jax.evaluation.protocol import evaluate_jax

    return evaluate_jax(act, episodes, seed, batch, record=record, red=red, sees_truth=sees_truth)


def print_report(rep: dict, title: str):
    m = rep["metrics"]
    print(f"\n{title}")
    print(f"score: mean {rep['score_mean']:.1f}  std {rep['score_std']:.1f}  se {rep['score_se']:.1f}  "
          f"min {rep['score_min']:.0f}  max {rep['score_max']:.0f}  (n={rep['episodes']})")
    print(f"{'clean hosts':22s} {m['clean_hosts']:.3f}     {'non-escalated':22s} {m['non_escalated']:.3f}")
    print(f"{'recovery precision':22s} {m['recovery_precision']:.3f}     {'recovery error %':22s} {m['recovery_error']:.1f}")
    print(f"{'mean TTR (steps)':22s} {m['mean_ttr']:.1f}      {'impacts / episode':22s} {m['impact_count']:.2f}")
    b = rep["breakdown"]
    if "by_type" in b:
        print("reward by type: " + ", ".join(f"{k} {v:.1f}" for k, v in b["by_type"].items())
              + f", restore cost {b['restore_cost']:.1f}")
