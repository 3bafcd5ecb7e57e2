//! Records the commit the crate is built from, and the build's profile, for the header of
//! the reports (`Made`): a report says which code made it.

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let dir = std::env::var("CARGO_MANIFEST_DIR").ok()?;
    let out = Command::new("git").args(args).current_dir(dir).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let commit = git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rustc-env=TVSYN_COMMIT={commit}");
    let profile = std::env::var("PROFILE").unwrap_or_default();
    let opt_level = std::env::var("OPT_LEVEL").unwrap_or_default();
    println!("cargo:rustc-env=TVSYN_BUILD={profile}, opt-level {opt_level}");
    // Built again when HEAD moves: HEAD itself, the branch it names, and the packed refs.
    if let Some(git_dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        let git_dir = Path::new(&git_dir);
        let branch = git(&["symbolic-ref", "-q", "HEAD"]);
        let watched =
            ["HEAD", "packed-refs"].into_iter().map(|f| git_dir.join(f)).chain(branch.map(|b| git_dir.join(b)));
        // A path that does not exist would run this script on every build.
        for path in watched.filter(|p| p.exists()) {
            println!("cargo:rerun-if-changed={}", path.display());
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
