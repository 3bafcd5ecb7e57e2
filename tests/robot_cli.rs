//! `tvsyn robot ...` end to end with a tiny trained policy: one trial logged to MCAP with its
//! figures, the experiment's table, and bad input.

use std::path::Path;

use tvsyn_e2e::{root, tvsyn, tvsyn_error, TempDir};

#[test]
fn a_tiny_policy_writes_on_the_arm_and_bad_input_is_refused() {
    let dir = TempDir::new("robot-cli");
    let demos = root().join("datasets/jqk-synthetic").display().to_string();
    let run = dir.join("run");
    tvsyn(&["train", "--model", "baseline-a", "--demos", &demos, "--hidden", "8", "--epochs", "1", "--out", &run])
        .unwrap();

    let log = dir.join("jqk.mcap");
    tvsyn(&["robot", "run", "--checkpoint", &run, "--pattern", "jqk", "--demos", &demos, "--out", &log]).unwrap();
    let messages = tvsyn_files::mcap_json::read_json_messages(Path::new(&log)).unwrap();
    let ticks: Vec<_> = messages.iter().filter(|m| m.topic == "/robot/tick").collect();
    assert!(!ticks.is_empty(), "the trial is logged");
    for field in
        ["joints", "joint_velocities", "motor_commands", "measured", "command", "tip", "contact_force", "policy_output"]
    {
        assert!(ticks[0].body.get(field).is_some(), "{field} is logged");
    }
    for figure in ["jqk.activity.png", "jqk.trace.png"] {
        assert!(dir.path().join(figure).exists(), "{figure}");
    }

    let out = dir.join("experiment");
    tvsyn(&["robot", "experiment", "--checkpoint", &run, "--demos", &demos, "--out", &out]).unwrap();
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(Path::new(&out).join("robot.json")).unwrap()).unwrap();
    assert_eq!((result["n_learned"].as_u64(), result["n_unlearned"].as_u64()), (Some(16), Some(11)));
    assert!(result["real_time_factor"].as_f64().unwrap() > 1.0);
    assert_eq!(std::fs::read_dir(Path::new(&out).join("logs")).unwrap().count(), 27, "one log per trial");

    // An arm whose joints are at their limits from the start stops every trial at once:
    // all failures, counted by reason, and no ink to draw.
    let stiff = dir.join("at-limits.json");
    std::fs::write(&stiff, r#"{"loop": {"safety": {"joint_margin": 3.0}}}"#).unwrap();
    let stopped = dir.join("stopped");
    tvsyn(&["robot", "experiment", "--checkpoint", &run, "--demos", &demos, "--config", &stiff, "--out", &stopped])
        .unwrap();
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(Path::new(&stopped).join("robot.json")).unwrap()).unwrap();
    assert_eq!((result["stopped"].as_u64(), result["stopped_by"]["joint_limit"].as_u64()), (Some(27), Some(27)));
    assert_eq!(result["total"].as_f64(), Some(0.0));
    assert!(!Path::new(&stopped).join("fig12-policy.png").exists());

    let err =
        tvsyn_error(&["robot", "run", "--checkpoint", &run, "--pattern", "jxk", "--demos", &demos, "--out", &log]);
    assert!(err.contains("--pattern jxk"), "{err}");
    let config = dir.join("arm.json");
    std::fs::write(&config, r#"{"plant": {"spring_stiffness": "stiff"}}"#).unwrap();
    let err = tvsyn_error(&[
        "robot",
        "run",
        "--checkpoint",
        &run,
        "--pattern",
        "jqk",
        "--demos",
        &demos,
        "--config",
        &config,
        "--out",
        &log,
    ]);
    assert!(err.contains("arm.json: not a robot configuration"), "{err}");
    let err =
        tvsyn_error(&["robot", "experiment", "--checkpoint", &dir.join("nothing"), "--demos", &demos, "--out", &out]);
    assert!(err.contains("nothing"), "{err}");
}
