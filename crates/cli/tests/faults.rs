//! Faults, with real processes of the `tvsyn` binary: a second writer of a run folder,
//! kills at seeded points of a training and of the pipeline (each resumed by the same
//! command to the uninterrupted result), a full disk, a stage record that does not parse.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use tvsyn_files::TempDir;

fn tvsyn() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_tvsyn"));
    command.current_dir(env!("CARGO_MANIFEST_DIR")).env("TVSYN_THREADS", "1");
    command
}

fn run(args: &[&str]) -> Output {
    tvsyn().args(args).output().expect("tvsyn runs")
}

fn spawn(args: &[&str]) -> Child {
    tvsyn().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("tvsyn starts")
}

fn text(output: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr))
}

fn kill(child: &mut Child) {
    // SAFETY: sending SIGKILL to our own child process.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) };
    let _ = child.wait();
}

/// Waits for `path` to exist (a lock taken, a checkpoint written).
fn wait_for(path: &Path, child: &mut Child) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while !path.exists() {
        assert!(child.try_wait().unwrap().is_none(), "the process ended before {} appeared", path.display());
        assert!(Instant::now() < deadline, "{} never appeared", path.display());
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A small corpus: the synthetic words, one trial each.
fn corpus(dir: &TempDir) -> String {
    let demos = dir.join("demos").display().to_string();
    let out = run(&["demos", "generate", "--seed", "5", "--trials", "1", "--out", &demos]);
    assert!(out.status.success(), "{}", text(&out));
    demos
}

/// The report's numbers: everything but times, the machine and the header (`made`).
fn numbers(out: &Path) -> serde_json::Value {
    let mut report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let object = report.as_object_mut().unwrap();
    object.remove("seconds");
    object.remove("cpu");
    object.remove("made");
    for entry in report["table4"]["robot"].as_object_mut().unwrap().values_mut() {
        entry.as_object_mut().unwrap().remove("real_time_factor");
    }
    for entry in report["table3"].as_object_mut().unwrap().values_mut() {
        entry.as_object_mut().unwrap().remove("seconds");
    }
    report
}

/// A seeded sequence of delays in [low, high) seconds (SplitMix64).
fn delays(seed: u64, count: usize, low: f64, high: f64) -> Vec<Duration> {
    let mut state = seed;
    (0..count)
        .map(|_| {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            let unit = (z ^ (z >> 31)) as f64 / u64::MAX as f64;
            Duration::from_secs_f64(low + unit * (high - low))
        })
        .collect()
}

fn pipeline(demos: &str, out: &Path) -> Vec<String> {
    let out = out.display().to_string();
    ["reproduce-paper", "--profile", "smoke", "--demos", demos, "--seeds", "1", "--jobs", "1", "--out", &out]
        .iter()
        .map(|s| s.to_string())
        .collect()
}

fn args(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn a_second_writer_of_a_run_folder_is_refused_naming_the_first_and_a_killed_ones_lock_is_taken_over() {
    let dir = TempDir::new("second-writer").unwrap();
    let demos = corpus(&dir);
    let out = dir.join("run");
    let command = pipeline(&demos, &out);
    let mut first = spawn(&args(&command));
    wait_for(&out.join("lock.json"), &mut first);
    let second = run(&args(&command));
    assert!(!second.status.success(), "the second writer ran: {}", text(&second));
    let refusal = text(&second);
    assert!(
        refusal.contains("is in use")
            && refusal.contains(&format!("process {}", first.id()))
            && refusal.contains("s ago"),
        "{refusal}"
    );
    // The first, killed: its lock is left behind, and the next run takes it over.
    kill(&mut first);
    assert!(out.join("lock.json").exists(), "a killed process leaves its lock");
    let third = run(&args(&command));
    assert!(third.status.success(), "{}", text(&third));
    assert!(
        text(&third).contains("took over the lock of") && text(&third).contains("no longer running"),
        "{}",
        text(&third)
    );
    assert!(!out.join("lock.json").exists(), "released at the end");
}

#[test]
fn a_training_killed_at_seeded_points_resumes_to_the_uninterrupted_training() {
    let dir = TempDir::new("kill-training").unwrap();
    let demos = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/jqk-synthetic").display().to_string();
    let train = |out: &Path| -> Vec<String> {
        let out = out.display().to_string();
        ["train", "--model", "baseline-a", "--demos", &demos, "--hidden", "16", "--epochs", "12", "--lr", "1e-3"]
            .iter()
            .map(|s| s.to_string())
            .chain(
                ["--checkpoint-every", "1", "--keep-lowest-every", "3", "--lr-final", "1e-4", "--out", &out]
                    .map(String::from),
            )
            .collect()
    };
    let straight = dir.join("straight");
    let done = run(&args(&train(&straight)));
    assert!(done.status.success(), "{}", text(&done));
    let started = Instant::now();
    let reference = run(&args(&train(&dir.join("timing"))));
    assert!(reference.status.success());
    let seconds = started.elapsed().as_secs_f64();
    let (mut killed, mut mid_write) = (0, 0);
    for (i, delay) in delays(27, 4, 0.15 * seconds, 0.9 * seconds).into_iter().enumerate() {
        let out = dir.join(format!("killed-{i}"));
        let mut child = spawn(&args(&train(&out)));
        std::thread::sleep(delay);
        if child.try_wait().unwrap().is_none() {
            kill(&mut child);
            killed += 1;
        }
        // What a kill in the middle of a checkpoint write leaves, made certain: a
        // half-written temporary beside the last whole checkpoint.
        let temporary = out.join(".tmp-999999-checkpoint.safetensors");
        if std::fs::read_dir(&out)
            .is_ok_and(|d| d.flatten().any(|e| e.file_name().to_string_lossy().starts_with(".tmp-")))
        {
            mid_write += 1;
        }
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(&temporary, b"half a checkpoint").unwrap();
        // The same command goes on (with --resume once a checkpoint exists).
        let mut resume = train(&out);
        if out.join("checkpoint.safetensors").exists() {
            resume.push("--resume".into());
        }
        let resumed = run(&args(&resume));
        assert!(resumed.status.success(), "kill {i} after {delay:?}: {}", text(&resumed));
        assert!(!temporary.exists(), "the resumed training cleaned the killed one's temporary");
        let log = |dir: &Path| -> Vec<String> {
            std::fs::read_to_string(dir.join("log.csv"))
                .unwrap()
                .lines()
                .map(|l| l.rsplit_once(',').map_or(l, |(head, _seconds)| head).to_string())
                .collect()
        };
        assert_eq!(log(&out), log(&straight), "kill {i} after {delay:?}: the log differs");
        let weights = |dir: &Path| {
            tvsyn_experiment::load_policy(dir)
                .unwrap()
                .model
                .named_vars()
                .iter()
                .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap())
                .collect::<Vec<_>>()
        };
        assert_eq!(weights(&out), weights(&straight), "kill {i} after {delay:?}: other weights");
    }
    eprintln!("{killed} of 4 trainings killed mid-run, {mid_write} in a checkpoint write");
    assert!(killed >= 2, "the delays missed the trainings: only {killed} killed");
}

#[test]
fn a_pipeline_killed_at_seeded_points_resumes_to_the_uninterrupted_report() {
    let dir = TempDir::new("kill-pipeline").unwrap();
    let demos = corpus(&dir);
    let straight = dir.join("straight");
    let started = Instant::now();
    let done = run(&args(&pipeline(&demos, &straight)));
    assert!(done.status.success(), "{}", text(&done));
    let seconds = started.elapsed().as_secs_f64();
    let out = dir.join("killed");
    let command = pipeline(&demos, &out);
    let mut killed = 0;
    // One folder killed again and again at seeded points of its whole run: the synergy
    // fits, the trainings, the evaluations, the arm and the report.
    for delay in delays(33, 4, 0.05 * seconds, 0.7 * seconds) {
        let mut child = spawn(&args(&command));
        std::thread::sleep(delay);
        if child.try_wait().unwrap().is_none() {
            kill(&mut child);
            killed += 1;
        }
    }
    let finished = run(&args(&command));
    assert!(finished.status.success(), "{}", text(&finished));
    assert_eq!(numbers(&out), numbers(&straight));
    assert!(killed >= 3, "the delays missed the pipeline: only {killed} killed");
}

/// The mount point of a small tmpfs, when this process may mount one (root on Linux).
fn small_disk(dir: &TempDir, kib: usize) -> Option<PathBuf> {
    let point = dir.join("disk");
    std::fs::create_dir_all(&point).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
        .arg(&point)
        .output()
        .is_ok_and(|o| o.status.success());
    mounted.then_some(point)
}

struct Unmount(PathBuf);

impl Drop for Unmount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_fails_the_checkpoint_write_naming_it_and_the_last_checkpoint_still_loads() {
    let dir = TempDir::new("full-disk").unwrap();
    let Some(disk) = small_disk(&dir, 1024) else {
        eprintln!("cannot mount a tmpfs here (not root?): the full-disk test is not run");
        return;
    };
    let _unmount = Unmount(disk.clone());
    let demos = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/jqk-synthetic").display().to_string();
    let out = disk.join("run").display().to_string();
    let train = ["train", "--model", "baseline-a", "--demos", &demos, "--hidden", "16", "--epochs", "1", "--out", &out];
    let first = run(&train);
    assert!(first.status.success(), "{}", text(&first));
    // Fill the disk but for a few KiB: less than a checkpoint.
    let checkpoint = disk.join("run/checkpoint.safetensors");
    let size = std::fs::metadata(&checkpoint).unwrap().len();
    let filler = disk.join("filler");
    let mut block = vec![0u8; 4096];
    let mut file = std::fs::File::create(&filler).unwrap();
    use std::io::Write;
    while file.write_all(&block).is_ok() {}
    drop(file);
    block.clear();
    let free_up = (size / 2) as usize;
    let len = std::fs::metadata(&filler).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&filler).unwrap().set_len(len - free_up as u64).unwrap();
    let failed = run(&[&train[..7], &["--epochs", "3", "--out", &out, "--resume"]].concat());
    assert!(!failed.status.success(), "a write on a full disk succeeded: {}", text(&failed));
    let message = text(&failed);
    assert!(message.contains("No space left on device") && message.contains(&out), "{message}");
    let loaded = tvsyn_experiment::load_policy(Path::new(&out)).expect("the last checkpoint still loads");
    assert_eq!(loaded.state.epochs_done, 1);
    assert!(
        !std::fs::read_dir(disk.join("run"))
            .unwrap()
            .flatten()
            .any(|e| e.file_name().to_string_lossy().starts_with(".tmp-")),
        "no temporary left"
    );
}

#[test]
fn a_stage_record_that_does_not_parse_is_computed_again_with_a_warning() {
    let dir = TempDir::new("bad-stage").unwrap();
    let demos = corpus(&dir);
    let out = dir.join("run");
    let command = pipeline(&demos, &out);
    let done = run(&args(&command));
    assert!(done.status.success(), "{}", text(&done));
    let before = numbers(&out);
    let stage = out.join("runs/baseline_a-seed0/stage.json");
    std::fs::write(&stage, b"{\"hash\": \"0123").unwrap();
    let again = run(&args(&command));
    assert!(again.status.success(), "{}", text(&again));
    let said = text(&again);
    assert!(said.contains("warning") && said.contains("stage.json does not parse"), "{said}");
    assert_eq!(numbers(&out), before, "the evaluation made again is the same");
}

#[test]
fn force_waits_for_a_training_that_still_holds_its_lock_before_emptying_the_folder() {
    let dir = TempDir::new("force-waits").unwrap();
    let demos = corpus(&dir);
    let out = dir.join("run");
    // Another run's folder, one of whose trainings is still writing (a cancelled cluster
    // job saving its last checkpoint): a live process of this host holds its lock.
    std::fs::create_dir_all(out.join("runs")).unwrap();
    std::fs::write(out.join("notes.txt"), b"not a run").unwrap();
    let mut writer = Command::new("sleep").arg("3").spawn().unwrap();
    let mut holder = tvsyn_files::lock::this_process("training baseline_a seed 0");
    holder.pid = writer.id();
    holder.process_start = None;
    let lock = out.join("runs/baseline_a-seed0.lock.json");
    std::fs::write(&lock, serde_json::to_string(&holder).unwrap()).unwrap();
    let started = Instant::now();
    let mut command = pipeline(&demos, &out);
    command.push("--force".into());
    // The writer ends (and its lock goes) while the pipeline waits.
    let remover = std::thread::spawn(move || {
        writer.wait().unwrap();
        std::fs::remove_file(lock).unwrap();
    });
    let forced = run(&args(&command));
    remover.join().unwrap();
    assert!(forced.status.success(), "{}", text(&forced));
    let said = text(&forced);
    assert!(said.contains("waiting for 1 training(s) still writing"), "{said}");
    assert!(started.elapsed() >= Duration::from_secs(2), "it did not wait");
    assert!(!out.join("notes.txt").exists(), "the folder was emptied");
}

#[test]
fn a_time_limit_warning_before_the_training_polls_is_kept_and_stops_it_after_a_checkpoint() {
    let dir = TempDir::new("early-usr1").unwrap();
    let demos = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/jqk-synthetic").display().to_string();
    let out = dir.join("run").display().to_string();
    let child =
        spawn(&["train", "--model", "baseline-a", "--demos", &demos, "--hidden", "8", "--epochs", "50", "--out", &out]);
    // While it starts (its handlers installed, the corpus not yet loaded).
    std::thread::sleep(Duration::from_millis(30));
    // SAFETY: signalling our own child process.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGUSR1) };
    let output = child.wait_with_output().unwrap();
    assert_ne!(output.status.code(), Some(138), "ended by the signal's default action: {}", text(&output));
    assert!(text(&output).contains("stopped at epoch"), "{}", text(&output));
    let loaded = tvsyn_experiment::load_policy(Path::new(&out)).unwrap();
    assert!(loaded.state.epochs_done < 50, "a checkpoint of the stopped run");
}
