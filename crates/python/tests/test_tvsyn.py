"""The Python package against the command line and hand-checkable cases.

Needs the `tvsyn` binary (`cargo build -p tvsyn-cli`; TVSYN_CLI overrides where it is)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import tvsyn

ROOT = Path(__file__).resolve().parents[3]
CORPUS = ROOT / "datasets" / "jqk-synthetic"


def cli() -> str:
    path = Path(os.environ.get("TVSYN_CLI", ROOT / "target" / "debug" / "tvsyn"))
    assert path.is_file(), f"no tvsyn binary at {path}: run `cargo build -p tvsyn-cli` or set TVSYN_CLI"
    return str(path)


@pytest.fixture(scope="module")
def corpus():
    return tvsyn.load_corpus(CORPUS)


def test_the_version_is_the_workspace_s():
    manifest = (ROOT / "Cargo.toml").read_text()
    assert f'version = "{tvsyn.__version__}"' in manifest


def test_extraction_is_the_command_line_s_bit_for_bit(corpus, tmp_path):
    ours = tvsyn.extract(corpus, 4, 25, seed=0)
    out = tmp_path / "n4k25.safetensors"
    subprocess.run(
        [cli(), "synergy", "extract", "--demos", str(CORPUS), "--n", "4", "--k", "25", "--out", str(out)],
        check=True,
        capture_output=True,
    )
    theirs = tvsyn.load_synergies(out)
    assert ours.synergies.shape == (4, 25, 4)
    assert np.array_equal(ours.synergies, theirs.synergies)
    assert (ours.r2, ours.r2_paper, ours.iterations) == (theirs.r2, theirs.r2_paper, theirs.iterations)
    table3 = json.loads(out.with_suffix(".table3.json").read_text())
    assert ours.table3["learned_paper"] == table3["learned_paper"]
    assert ours.table3["unlearned_paper"] == table3["unlearned_paper"]


def test_two_extractions_in_two_threads_equal_the_serial_ones(corpus):
    serial = [tvsyn.extract(corpus, 4, 25, seed=s, threads=1).synergies for s in (0, 1)]
    parallel = [None, None]

    def run(s):
        parallel[s] = tvsyn.extract(corpus, 4, 25, seed=s, threads=1).synergies

    threads = [threading.Thread(target=run, args=(s,)) for s in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(serial, parallel):
        assert np.array_equal(a, b)
    assert not np.array_equal(serial[0], serial[1]), "two seeds should give two extractions"


def test_python_runs_while_an_extraction_computes(corpus):
    # With a switch interval of 100 s no thread is preempted: the worker keeps the
    # interpreter from `before` to `after` unless the extraction releases it, and only then
    # does this thread take turns in between.
    turns, counts = [], {}

    def work():
        counts["before"] = len(turns)
        tvsyn.extract(corpus, 4, 25, threads=1)
        counts["after"] = len(turns)

    interval = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    try:
        worker = threading.Thread(target=work)
        worker.start()
        while worker.is_alive():
            time.sleep(0)
            turns.append(None)
    finally:
        sys.setswitchinterval(interval)
    assert counts["after"] > counts["before"], counts


def test_the_synergy_input_is_the_filtered_displacement_in_its_non_negative_form(corpus):
    p = corpus.positions[0]
    x = np.vstack([np.diff(p, axis=0), np.zeros((1, 2))])
    v = np.zeros_like(x)
    v[0] = x[0]
    for t in range(1, len(x)):
        v[t] = 0.5 * v[t - 1] + 0.5 * x[t]
    for filter, d in (("none", x), ("iir", v)):
        signal = tvsyn.synergy_input(corpus, filter=filter)[0]
        assert np.allclose(signal, np.hstack([np.maximum(d, 0), -np.minimum(d, 0)]), rtol=0, atol=1e-18), filter
    learned = tvsyn.synergy_input(corpus, split="learned")
    assert len(learned) == corpus.splits.count("learned") == 48


def test_an_encoding_rebuilds_what_its_events_say(corpus):
    ex = tvsyn.extract(corpus, 4, 25, seed=0)
    onsets, which, amplitudes = ex.events(0)
    activity = ex.activity(0)
    assert activity.shape == (len(corpus.positions[0]), 4)
    expected = np.zeros_like(activity)
    np.add.at(expected, (onsets.astype(int), which.astype(int)), amplitudes)
    assert np.array_equal(activity, expected)
    # The reconstruction is the synergies placed at the onsets, scaled by the amplitudes.
    rebuilt = np.zeros((activity.shape[0], 4))
    for t, n, c in zip(onsets.astype(int), which.astype(int), amplitudes):
        rebuilt[t : t + 25] += c * ex.synergies[n][: rebuilt.shape[0] - t]
    assert np.allclose(ex.reconstruct(0), rebuilt, rtol=0, atol=1e-15)
    # Decoding the activity is the start plus the running sum of the rebuilt displacements.
    start = corpus.positions[0][0]
    displacement = ex.reconstruct(0)[:, :2] - ex.reconstruct(0)[:, 2:]
    assert np.allclose(ex.decode(activity, start), start + np.cumsum(displacement, axis=0), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="decode"):
        ex.decode(activity[:, :3], start)


def test_a_corpus_of_arrays_saves_and_reads_back(tmp_path):
    rng = np.random.default_rng(0)
    positions = [np.cumsum(rng.normal(size=(90 + i, 3)), axis=0) for i in range(4)]
    corpus = tvsyn.Corpus(
        positions, ["reach", "reach-grasp", "reach", "grasp"], ["learned"] * 3 + ["unlearned"],
        channels=["x", "y", "z"],
    )
    assert corpus.trials == [1, 1, 2, 1]
    for path in (tmp_path / "csv", tmp_path / "corpus.mcap"):
        corpus.save(path)
        back = tvsyn.load_corpus(path)
        assert back.patterns == corpus.patterns and back.splits == corpus.splits
        assert back.channels == ["x", "y", "z"] and back.dt == 0.05
        for a, b in zip(back.positions, positions):
            assert np.array_equal(a, b)


def test_a_fortran_ordered_array_is_read_by_its_rows():
    rows = np.asfortranarray(np.arange(200.0).reshape(100, 2))
    corpus = tvsyn.Corpus([rows], ["jqk"])
    assert np.array_equal(corpus.positions[0], rows)


def test_demonstrations_scored_against_themselves_are_all_successes(corpus):
    rates = tvsyn.success_rates(corpus, corpus)
    assert (rates["learned"], rates["unlearned"], rates["total"]) == (100.0, 100.0, 100.0)
    assert rates["n_learned"] + rates["n_unlearned"] == len(corpus)


def test_the_two_readings_of_the_rule_differ_on_a_hand_made_case():
    line = lambda slope: np.stack([np.linspace(0, 1, 100), slope * np.linspace(0, 1, 100)], axis=1)
    demos = tvsyn.Corpus([line(0.0), line(0.1), line(1.0)], ["jjj", "jjj", "qqq"], ["learned"] * 3)
    # Near one "jjj" and the "qqq": at least one of the two nearest is its own, not both.
    written = tvsyn.Corpus([line(0.52)], ["jjj"], ["learned"])
    assert tvsyn.success_rates(written, demos)["total"] == 100.0
    assert tvsyn.success_rates(written, demos, rule="both")["total"] == 0.0


def test_errors_are_exceptions_with_the_command_line_s_message(tmp_path):
    with pytest.raises(tvsyn.TvsynError, match="no such file or folder"):
        tvsyn.load_corpus(tmp_path / "missing")
    with pytest.raises(ValueError, match="name them with channels"):
        tvsyn.Corpus([np.zeros((100, 3))], ["jqk"])
    with pytest.raises(ValueError, match="unknown synergy update"):
        tvsyn.extract(tvsyn.load_corpus(CORPUS), 4, 25, update="newton")
    broken = tmp_path / "broken"
    tvsyn.Corpus([np.zeros((100, 2)) + [[0.0, 1.0]]], ["jqk"]).save(broken)
    demo = next(p for p in broken.rglob("*.csv") if p.name != "index.csv")
    lines = demo.read_text().splitlines()
    lines[5] = "0.2,0.0,not-a-number"
    demo.write_text("\n".join(lines) + "\n")
    with pytest.raises(tvsyn.TvsynError, match=r"jqk_1.csv:6: y is \"not-a-number\", expected a number"):
        tvsyn.load_corpus(broken)


SMALL = dict(layers=1, hidden=16, lr=1e-3, batch=8, checkpoint_every=1, keep_lowest_every=0)


@pytest.fixture(scope="module")
def synergy_file(corpus, tmp_path_factory):
    path = tmp_path_factory.mktemp("synergies") / "n4k25.safetensors"
    tvsyn.extract(corpus, 4, 25, seed=0).save(path)
    return path


def test_saved_synergies_read_back_as_they_were(corpus, synergy_file):
    back = tvsyn.load_synergies(synergy_file)
    ours = tvsyn.extract(corpus, 4, 25, seed=0)
    assert np.array_equal(back.synergies, ours.synergies)
    assert back.algorithm == "scaled-gradient" and back.table3 is None
    # Encoded again with the synergies held fixed: the extraction's own encodings.
    again = back.encode(corpus)
    for demo in (0, 40, 80):
        assert all(np.array_equal(a, b) for a, b in zip(again.events(demo), ours.events(demo)))
    assert again.table3 == ours.table3


def test_a_training_stopped_by_ctrl_c_resumes_to_the_uninterrupted_one(corpus, synergy_file, tmp_path):
    whole = tvsyn.train(corpus, tmp_path / "whole", "proposed", synergies=synergy_file, epochs=4, **SMALL)
    assert whole["stopped"] is False and whole["state"]["epochs_done"] == 4
    epochs = []

    def interrupt_at_the_second_epoch(task, position, total, message):
        if task != "message" and position == 2:
            raise KeyboardInterrupt
        epochs.append((task, position, total))

    with pytest.raises(KeyboardInterrupt):
        tvsyn.train(
            corpus, tmp_path / "cut", "proposed", synergies=synergy_file, epochs=4,
            progress=interrupt_at_the_second_epoch, **SMALL,
        )
    assert any(total == 4 for _, _, total in epochs), epochs
    stopped = tvsyn.load_policy(tmp_path / "cut")
    assert 1 <= stopped.state["epochs_done"] < 4
    resumed = tvsyn.train(corpus, tmp_path / "cut", "proposed", synergies=synergy_file, epochs=4, resume=True, **SMALL)
    losses = lambda state: [{k: v for k, v in e.items() if k != "seconds"} for e in state["history"]]
    assert len(losses(resumed["state"])) == 4
    assert losses(resumed["state"]) == losses(whole["state"])


def test_a_baseline_trains_and_generation_is_the_command_line_s(corpus, tmp_path):
    out = tmp_path / "baseline"
    tvsyn.train(corpus, out, "baseline-a", epochs=2, **SMALL)
    policy = tvsyn.load_policy(out)
    assert "BaselineA" in repr(policy)
    words = policy.generate(corpus)
    assert words.patterns == corpus.patterns and words.splits == corpus.splits
    generated = tmp_path / "generated"
    printed = subprocess.run(
        [cli(), "generate", "--checkpoint", str(out), "--demos", str(CORPUS), "--out", str(generated)],
        check=True,
        capture_output=True,
        text=True,
    )
    theirs = tvsyn.load_corpus(generated / "trajectories.mcap")
    for a, b in zip(words.positions, theirs.positions):
        assert np.array_equal(a, b)
    # Stepped one tick at a time on its own commands, the policy writes the rollout's word.
    stepper = policy.stepper(corpus.patterns[0], corpus.positions[0][0])
    position = corpus.positions[0][0]
    stepped = [position]
    for _ in range(len(words.positions[0]) - 1):
        position = stepper.step(position)
        stepped.append(position)
    assert np.allclose(np.array(stepped), words.positions[0], rtol=0, atol=1e-9)
    assert len(stepper.output) == 2
    # The rule's figures as the command line prints them, from Python's rates.
    for name, rule in (("at least one of the top two", "at-least-one"), ("both of the top two", "both")):
        r = tvsyn.success_rates(words, corpus, rule=rule)
        line = (
            f"success ({name}): learned {r['learned']:.1f} % of {r['n_learned']}, unlearned {r['unlearned']:.1f} % "
            f"of {r['n_unlearned']}, total {r['total']:.1f} % of {r['n_learned'] + r['n_unlearned']}"
        )
        assert line in printed.stdout + printed.stderr, (line, printed.stdout)


def test_the_pipeline_runs_from_python_and_returns_its_report(tmp_path):
    report = tvsyn.run_experiment(CORPUS, tmp_path / "run", profile="smoke", paper=True)
    assert (tmp_path / "run" / "report.json").is_file()
    assert json.loads((tmp_path / "run" / "report.json").read_text()) == report
    assert "proposed_N4_K25" in report["table4"]["autoregressive"]


def test_ctrl_c_during_a_training_saves_a_checkpoint_and_raises_keyboard_interrupt(tmp_path):
    # No progress callable: the training itself must notice the signal.
    run = tmp_path / "run"
    script = f"""
import sys, tvsyn
corpus = tvsyn.load_corpus({str(CORPUS)!r})
try:
    tvsyn.train(corpus, {str(run)!r}, "baseline-a", epochs=2000, layers=1, hidden=16, batch=8, checkpoint_every=1)
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(0)
sys.exit(1)
"""
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    waited = 0.0
    while not (run / "checkpoint.safetensors").exists() and child.poll() is None and waited < 120:
        time.sleep(0.05)
        waited += 0.05
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=300)
    assert child.returncode == 0 and "interrupted" in out, out
    done = tvsyn.load_policy(run).state["epochs_done"]
    assert 1 <= done < 2000, done
