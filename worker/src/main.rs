//! `tampkit-worker`: runs one shard of a stage in its own process (see `pipeline::worker`).
//! This binary links libtorch (through `learn`), which is why it is not the `tampkit` binary.
//!
//! `tampkit-worker shard TASK.json` runs a shard; `tampkit-worker info` prints what libtorch
//! can do here; `tampkit-worker bench-train defaults|paper THREADS STEPS [BATCH.safetensors]` times training
//! steps for `tampkit bench train` and `tampkit-worker bench-sim THREADS EPISODES PHASE_STEPS
//! REPEATS` the executor for `tampkit bench sim` (one `key value…` line per measurement).

use std::process::ExitCode;

/// glibc's malloc, which libtorch's CPU allocator calls, serves blocks above its mmap
/// threshold with fresh mappings and unmaps them when freed. A training step allocates and
/// frees the same tens of megabytes of tensors every step, so each step would page-fault all of
/// them in again (the kernel's share of a step's time). The threshold at its maximum (32 MiB)
/// and the heap trimmed only past 1 GiB keep freed blocks in the process for the next step.
fn keep_freed_memory() {
    // SAFETY: mallopt only sets allocator parameters; it is called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

fn main() -> ExitCode {
    keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["shard", task] => {
            pipeline::init_logging(false, "warn");
            // The catalogue's stages, with the heavy half of those that link libtorch.
            let mut registry = catalog::registry();
            registry.register(learn::train::stage());
            registry.register(eval::stage::stage());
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
        ["bench-train", config, threads, steps, rest @ ..] if rest.len() <= 1 => {
            let (Some(config), Ok(threads), Ok(steps)) = (
                learn::bench::Config::parse(config),
                threads.parse::<i32>(),
                steps.parse::<usize>(),
            ) else {
                eprintln!(
                    "error: bench-train defaults|paper THREADS STEPS: a configuration and two integers"
                );
                return ExitCode::from(2);
            };
            let out = rest.first().map(std::path::Path::new);
            match learn::bench::run(
                learn::bench::Shape::default(),
                config,
                threads,
                3,
                steps,
                out,
            ) {
                Ok(b) => {
                    println!("transitions {}", b.transitions);
                    println!("prepare_s {}", b.prepare_s);
                    let s: Vec<String> = b.step_s.iter().map(|s| s.to_string()).collect();
                    println!("step_s {}", s.join(" "));
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: libtorch: {e}");
                    ExitCode::from(1)
                }
            }
        }
        ["bench-sim", threads, episodes, phase_steps, repeats] => {
            let parsed = (
                threads.parse::<i32>(),
                episodes.parse::<usize>(),
                phase_steps.parse::<usize>(),
                repeats.parse::<usize>(),
            );
            let (Ok(threads), Ok(episodes), Ok(phase_steps), Ok(repeats)) = parsed else {
                eprintln!("error: bench-sim THREADS EPISODES PHASE_STEPS REPEATS: four integers");
                return ExitCode::from(2);
            };
            let b = eval::bench::run(threads, episodes, phase_steps, repeats);
            let join = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(" ");
            println!("episodes {}", b.episodes);
            println!("steps {}", b.steps);
            println!("execute_s {}", join(&b.execute_s));
            println!("network_s {}", join(&b.network_s));
            println!("physics_s {}", join(&b.physics_s));
            ExitCode::SUCCESS
        }
        _ => {
            eprintln!(
                "usage: tampkit-worker shard TASK.json | tampkit-worker info | tampkit-worker bench-train defaults|paper THREADS STEPS [BATCH.safetensors] | tampkit-worker bench-sim THREADS EPISODES PHASE_STEPS REPEATS"
            );
            ExitCode::from(2)
        }
    }
}
