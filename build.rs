//! Records the git commit the binary was built from (`TAMPKIT_GIT`), for run records, and
//! gives this package's test binaries (not `tampkit`) an rpath to libtorch: the learning tests
//! link it through `tampkit-learn`, a dev-dependency, whose `DEP_TCH_LIBTORCH_LIB` a build
//! script only sees for normal dependencies, so the directory is asked of the python3 on PATH
//! (the `.venv`'s, as torch-sys does with LIBTORCH_USE_PYTORCH).
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".into());
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    println!(
        "cargo:rustc-env=TAMPKIT_GIT={commit}{}",
        if dirty { "-dirty" } else { "" }
    );
    let torch_lib = Command::new("python3")
        .args([
            "-c",
            "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))",
        ])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if let Some(dir) = torch_lib {
        println!("cargo:rustc-link-arg-tests=-Wl,-rpath,{dir}");
    }
    for p in [".git/HEAD", ".git/index", ".git/refs/heads"] {
        println!("cargo:rerun-if-changed={p}");
    }
}
