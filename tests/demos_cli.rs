//! `tvsyn demos ...` end to end: generate, stats, export, import, plot, and bad input.

use tvsyn_e2e::{tvsyn, tvsyn_error, TempDir};

#[test]
fn generate_export_import_plot_round_trip() {
    let dir = TempDir::new("demos-cli");
    let out = dir.join("corpus");
    tvsyn(&["demos", "generate", "--seed", "5", "--trials", "2", "--out", &out]).unwrap();
    let original = tvsyn_demos::files::load(std::path::Path::new(&out)).unwrap();
    assert_eq!(original.len(), 54);

    let csv = dir.join("exported");
    tvsyn(&["demos", "export", "--demos", &format!("{out}/corpus.mcap"), "--csv", &csv]).unwrap();
    let mcap = dir.join("imported.mcap");
    tvsyn(&["demos", "import", "--csv", &csv, "--out", &mcap]).unwrap();
    let back = tvsyn_demos::files::load(std::path::Path::new(&mcap)).unwrap();
    for (a, b) in original.demos().iter().zip(back.demos()) {
        assert_eq!((&a.pattern, a.trial, a.split, &a.positions), (&b.pattern, b.trial, b.split, &b.positions));
    }

    tvsyn(&["demos", "stats", "--demos", &mcap]).unwrap();
    tvsyn(&["demos", "stats", "--demos", &csv, "--json"]).unwrap();
    let png = dir.join("fig.png");
    tvsyn(&["demos", "plot", "--demos", &out, "--out", &png]).unwrap();
    let strokes = dir.join("strokes.png");
    tvsyn(&["demos", "strokes", "--pattern", "kqj", "--out", &strokes]).unwrap();
    for f in [png, dir.join("fig.svg"), strokes, dir.join("strokes.svg")] {
        let bytes = std::fs::read(&f).unwrap();
        assert!(bytes.len() > 1000, "{f} is too small to be a figure");
    }
    let png_bytes = std::fs::read(dir.join("fig.png")).unwrap();
    assert_eq!(&png_bytes[1..4], b"PNG");
}

#[test]
fn generate_refuses_to_overwrite_without_force() {
    let dir = TempDir::new("demos-force");
    let out = dir.join("c");
    tvsyn(&["demos", "generate", "--trials", "1", "--out", &out]).unwrap();
    let e = tvsyn_error(&["demos", "generate", "--trials", "1", "--out", &out]);
    assert!(e.contains("already holds a corpus") && e.contains("--force"), "{e}");
    tvsyn(&["demos", "generate", "--trials", "1", "--out", &out, "--force"]).unwrap();
}

#[test]
fn bad_demos_paths_say_what_is_wrong() {
    let dir = TempDir::new("demos-bad");
    let e = tvsyn_error(&["demos", "stats", "--demos", &dir.join("missing.mcap")]);
    assert!(e.contains("missing.mcap") && e.contains("no such file"), "{e}");
    let e = tvsyn_error(&["demos", "stats", "--demos", &dir.join("")]);
    assert!(e.contains("not a corpus"), "{e}");
    std::fs::write(dir.path().join("index.csv"), "file,pattern,trial\na.csv,jqk,1\n").unwrap();
    std::fs::write(dir.path().join("a.csv"), "t,x,y\n0,0,0\n0.05,inf,0\n").unwrap();
    let e = tvsyn_error(&["demos", "stats", "--demos", &dir.join("")]);
    assert!(e.contains("a.csv:3") && e.contains("finite"), "{e}");
    let e = tvsyn_error(&["demos", "strokes", "--pattern", "jzk", "--out", &dir.join("x.png")]);
    assert!(e.contains("\"z\"") && e.contains("j, q, k"), "{e}");
}

#[test]
fn help_explains_the_commands() {
    let e = tvsyn(&["demos", "--help"]).unwrap_err();
    let help = e.downcast_ref::<clap::Error>().map(|c| c.to_string()).unwrap_or_default();
    assert!(help.contains("generate") && help.contains("Synthesise"), "{help}");
}
