//! `tampkit-worker`: runs one shard of a stage in its own process (see `pipeline::worker`).
//! This binary links libtorch (through `learn`), which is why it is not the `tampkit` binary.
//!
//! `tampkit-worker shard TASK.json` runs a shard; `tampkit-worker info` prints what libtorch
//! can do here.

use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["shard", task] => {
            pipeline::init_logging(false, "warn");
            let registry = catalog::registry();
            match pipeline::worker::serve_task(&registry, std::path::Path::new(task)) {
                Ok(rec) => {
                    println!("{}", rec.id);
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::from(1)
                }
            }
        }
        ["info"] => match learn::torch_info() {
            Ok(info) => {
                println!("libtorch probe: {}", info.probe);
                println!(
                    "cuda available: {} ({} devices)",
                    info.cuda_available, info.cuda_devices
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: libtorch: {e}");
                ExitCode::from(1)
            }
        },
        _ => {
            eprintln!("usage: tampkit-worker shard TASK.json | tampkit-worker info");
            ExitCode::from(2)
        }
    }
}
