use super::*;

#[test]
fn an_output_path_with_spaces_and_percents_names_its_own_file() {
    let value = output_pattern(Path::new("/scratch/my runs/100%"), "baseline_b-seed", "%a.log");
    assert_eq!(value, "\"/scratch/my runs/100%%/baseline_b-seed%a.log\"");
    let script = job_script("m", &[format!("--output={value}")], Path::new("/w"), "tvsyn x");
    assert!(script.contains("#SBATCH --output=\"/scratch/my runs/100%%/baseline_b-seed%a.log\"\n"), "{script}");
}

#[test]
fn an_array_task_state_is_found_by_task_and_a_plain_job_by_its_id() {
    let states: BTreeMap<String, String> = [("12_0", "RUNNING"), ("12_2", "CANCELLED"), ("13", "PENDING")]
        .into_iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect();
    assert_eq!(task_state(&states, "12", Some(0)), Some("RUNNING"));
    assert_eq!(task_state(&states, "12", Some(2)), Some("CANCELLED"));
    assert_eq!(task_state(&states, "12", Some(1)), None, "a task squeue no longer lists");
    // A job that is no array (the report) goes by its id.
    assert_eq!(task_state(&states, "13", None), Some("PENDING"));
    assert!(is_active("PENDING") && is_active("REQUEUED") && is_active("COMPLETING"));
    assert!(!is_active("COMPLETED") && !is_active("CANCELLED") && !is_active("TIMEOUT"));
}

#[test]
fn a_job_script_quotes_what_the_shell_would_split() {
    assert_eq!(shell_quote("a b"), "'a b'");
    assert_eq!(shell_quote("it's"), r"'it'\''s'");
    let script = job_script("m", &["--array=0,2".to_string()], Path::new("/w"), "tvsyn x");
    let lines: Vec<&str> = script.lines().collect();
    assert_eq!(lines[0], "#!/bin/bash");
    assert!(lines.contains(&"#SBATCH --job-name=tvsyn-m") && lines.contains(&"#SBATCH --array=0,2"));
    // exec: the job's signals (--signal=B:USR1) reach tvsyn, not a shell around it.
    assert_eq!(lines.last(), Some(&"exec tvsyn x"));
    assert!(lines.contains(&"cd '/w'"), "the job starts where it was submitted: {script}");
}
