"""Reads the TensorBoard run of `train learn` with TensorBoard's own reader (EventAccumulator)
and holds it against the CSV record(s) of the same run.

usage: tensorboard_check.py RUN_DIR RECORD.csv [RECORD.csv ...]
The CSVs are the records of the run's `train learn` calls in order (a resumed run writes the
record of its own updates only). Prints `name: value` lines; exits non-zero on any failure.
"""
import csv
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

# Stable-Baselines3's tags (its logger names) and the CSV column each carries; `None` for the
# figures the record does not hold (checked for range below).
SB3 = {
    "rollout/ep_rew_mean": "mean_return",
    "rollout/ep_len_mean": "mean_length",
    "rollout/success_rate": "success_rate",
    "train/loss": "loss",
    "train/policy_gradient_loss": "policy_loss",
    "train/value_loss": "value_loss",
    "train/entropy_loss": "-entropy",
    "train/approx_kl": "approx_kl",
    "train/clip_fraction": "clip_fraction",
    "train/explained_variance": "explained_variance",
    "train/learning_rate": None,
    "train/clip_range": None,
    "train/std": None,
    "time/fps": None,
}
# Ours, under the same prefixes.
OURS = {
    "rollout/crash_rate": "crash_rate",
    "rollout/gates_per_episode": "gates_per_episode",
    "rollout/miss_rate": "miss_rate",
    "rollout/episodes": "episodes",
    "time/steps_per_s": "steps_per_s",
    "time/rollout_s": "rollout_s",
    "time/update_s": "update_s",
}
EPISODE_TAGS = {t for t in list(SB3) + list(OURS) if t.startswith("rollout/")} - {
    "rollout/episodes"
}


def tolerance(text: str, value: float) -> float:
    """Half a unit of the CSV's last printed digit, plus float32's rounding of the value."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0 ** -decimals * 1.001 + 1e-6 * abs(value)


def main() -> int:
    run_dir, csvs = sys.argv[1], sys.argv[2:]
    rows, parts = [], []
    for path in csvs:
        with open(path, newline="") as f:
            part = list(csv.DictReader(f))
        rows.extend(part)
        parts.append(len(part))
    assert rows, "no rows in the records"

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    want = set(SB3) | set(OURS)
    assert tags == want, f"missing {sorted(want - tags)}, unexpected {sorted(tags - want)}"

    steps = [int(r["env_steps"]) for r in rows]
    with_episodes = [r for r in rows if int(r["episodes"]) > 0]
    checked = 0
    for tag in sorted(tags):
        events = acc.Scalars(tag)
        expect = with_episodes if tag in EPISODE_TAGS else rows
        assert len(events) == len(expect), f"{tag}: {len(events)} points, {len(expect)} rows"
        got_steps = [e.step for e in events]
        assert got_steps == [int(r["env_steps"]) for r in expect], f"{tag}: steps {got_steps}"
        assert all(a < b for a, b in zip(got_steps, got_steps[1:])), f"{tag}: {got_steps}"
        walls = [e.wall_time for e in events]
        assert all(a <= b for a, b in zip(walls, walls[1:])), f"{tag}: wall times {walls}"
        column = SB3.get(tag, OURS.get(tag))
        for e, r in zip(events, expect):
            if column is None:
                continue
            sign = -1.0 if column.startswith("-") else 1.0
            text = r[column.lstrip("-")]
            want_v = sign * float(text)
            assert abs(e.value - want_v) <= tolerance(text, want_v), (
                f"{tag} at step {e.step}: {e.value} in TensorBoard, {text} in the CSV"
            )
            checked += 1
        if tag == "train/clip_range":
            assert all(abs(e.value - events[0].value) < 1e-9 for e in events), tag
            assert 0.0 < events[0].value < 1.0, tag
        if tag == "train/learning_rate":
            assert all(0.0 < e.value <= 1.0 for e in events), tag
            # The schedule anneals over each `train learn`'s budget: never up within one.
            vals, at = [e.value for e in events], 0
            for n in parts:
                seg = vals[at:at + n]
                assert all(a >= b for a, b in zip(seg, seg[1:])), f"{tag}: {vals}"
                at += n
        if tag == "train/std":
            assert all(0.0 < e.value < 3.0 for e in events), f"{tag}: {events}"

    # time/fps is SB3's: steps since this `train learn` started over the time since then. Each
    # CSV is one `train learn`, started where the one before it ended (0 for the first).
    fps = {e.step: e.value for e in acc.Scalars("time/fps")}
    start = 0
    for path in csvs:
        with open(path, newline="") as f:
            part = list(csv.DictReader(f))
        for r in part:
            done = int(r["env_steps"]) - start
            w = float(r["wall_s"])  # printed to 1 ms
            lo, hi = done / (w + 0.0005), done / max(w - 0.0005, 1e-9)
            v = fps[int(r["env_steps"])]
            assert lo * 0.999 <= v <= hi * 1.001, f"time/fps {v} not in [{lo}, {hi}]: {r}"
            checked += 1
        start = int(part[-1]["env_steps"])

    print("tensorboard_check: ok")
    print(f"tags: {len(tags)}")
    print(f"points: {len(acc.Scalars('train/loss'))}")
    print(f"first_step: {steps[0]}")
    print(f"last_step: {steps[-1]}")
    print(f"values_checked: {checked}")
    print(f"file_version: {acc.file_version}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
