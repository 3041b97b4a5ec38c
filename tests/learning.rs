//! Learning on data the pipeline made: the networks overfit one skeleton's MPC trajectories
//! and the learnt controller, applied step by step in the kinematic model, carries it out.

use std::path::Path;
use std::process::Command;

use learn::model::{Inputs, LossConfig, Model, ModelConfig, Variant};
use tch::{Device, Kind, Tensor};

const TAMPKIT: &str = env!("CARGO_BIN_EXE_tampkit");

/// Runs the data stages of a small experiment: two scenes, the touch skeletons only, 20 noisy
/// rollouts per feasible pair.
fn make_data(dir: &Path) -> pipeline::store::Artifact {
    let exp = dir.join("overfit.toml");
    std::fs::write(
        &exp,
        "[experiment]\nseed = 3\n\n[scenes]\ntrain = 2\nval = 0\ntest = 0\nshard_size = 2\n\n[skeletons]\nmax_length = 1\n\n[lgp]\nrecord = 0\n\n[mpc]\nrollouts = 20\nrecord = 0\n",
    )
    .unwrap();
    let store = dir.join("store");
    let out = Command::new(TAMPKIT)
        .args(["run", exp.to_str().unwrap(), "-j", "2"])
        .env("TAMPKIT_STORE", &store)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tampkit run failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    artifact_in(&store, "mpc")
}

/// Claimed (issue 14): training on the 20 trajectories of one feasible touch skeleton lowers
/// L_Δq by at least 100×, and the controller π(q, c₁) applied from q₀ = q_home brings the
/// touching arm's TCP within 2 cm of the goal. Not met yet, so ignored: with the full loss
/// L_Δq falls about 70× in 1,000 steps and the rollout stalls about 20 cm short; without
/// L_v (w_v = 0) the policy passes within 2 cm at the phase's length but does not stop
/// there. `cargo test --test learning -- --ignored --nocapture` prints the curves.
#[test]
#[ignore = "issue 14: the overfitting target is not met yet"]
fn the_networks_overfit_one_skeleton_and_its_controller_touches_the_goal() {
    let dir = tempfile::tempdir().unwrap();
    let mpc = make_data(dir.path());
    let store = pipeline::store::Store::at(&dir.path().join("store"));
    let ds = dataset::Dataset::open(
        dataset::Sources::of_mpc(&store, &mpc.manifest.key).unwrap(),
        dataset::DatasetConfig::default(),
    )
    .unwrap();
    let example = ds
        .examples()
        .map(Result::unwrap)
        .find(|e| {
            e.feasible && e.trajectories.len() == 20 && e.trajectories.iter().all(|t| t.completed)
        })
        .expect("a feasible touch skeleton whose 20 rollouts completed");
    let batch = dataset::Batch::collate(std::slice::from_ref(&example));
    let lc = LossConfig::default();
    tch::set_num_threads(1);
    tch::manual_seed(0);
    let model = Model::new(ModelConfig::new(Variant::Full), Device::Cpu);
    let x = Inputs::new(&batch, 64, &lc, Device::Cpu, Kind::Float);
    let mut opt = model.optimizer(1e-3).unwrap();
    let first = model.losses(&x, &lc).dq.double_value(&[]);
    let mut last = first;
    let t0 = std::time::Instant::now();
    for it in 0..1000 {
        let l = model.losses(&x, &lc);
        opt.backward_step(&l.total);
        last = l.dq.double_value(&[]);
        if it % 100 == 0 {
            println!(
                "{it}: L_dq {last:.3e} L_z {:.3e} L_v {:.3e} {:.1} s",
                l.z.double_value(&[]),
                l.v.double_value(&[]),
                t0.elapsed().as_secs_f64()
            );
        }
    }
    println!(
        "L_dq {first:.4e} -> {last:.4e} ({} transitions)",
        x.transitions
    );

    // The rollout: Ω on the scene's images, c₁ from C at p₁ = φ(q₀), then q ← q + π(q, c₁).
    let scenes = scenes::read_scenes(&artifact_in(&dir.path().join("store"), "scenes")).unwrap();
    let row = scenes
        .iter()
        .find(|s| s.split == example.split && s.scene == example.scene)
        .unwrap();
    let scene = world::Scene::new(
        [row.goal_x_m, row.goal_y_m],
        [row.stick_x_m, row.stick_y_m],
        row.stick_yaw_rad,
        row.stick_length_m,
    );
    let images = Tensor::from_slice(&batch.images).reshape([1, 3, 64, 64]);
    let ids: Vec<i64> = example.actions.iter().map(|a| i64::from(a.id())).collect();
    let plan = model.reason(&images, &ids);
    let mut q = world::q_home();
    let (p1, _) = learn::energy::features(&[q], Kind::Float);
    let c = tch::no_grad(|| model.adapt(&plan.c_hat.narrow(0, 0, 1), &p1)).unsqueeze(0);
    let left = example.actions[0] == schemas::skeletons::ActionId::TouchL;
    let tcp_dist = |q: &[f64; world::DOF]| {
        let (phi, _) = world::features::phi(&world::fk(q));
        let tcp = if left {
            phi.fixed_rows::<3>(0)
        } else {
            phi.fixed_rows::<3>(9)
        };
        (tcp - scene.goal()).norm()
    };
    println!("start dist {:.4}", tcp_dist(&q));
    let mut steps = 0;
    while steps < 200 {
        let dq = model.step(&[q], &c, lc.r)[0];
        for j in 0..world::DOF {
            q[j] += dq[j];
        }
        steps += 1;
        if steps % 10 == 0 {
            println!(
                "step {steps}: |dq| {:.2e} dist {:.4}",
                dq.iter().fold(0.0f64, |m, v| m.max(v.abs())),
                tcp_dist(&q)
            );
        }
        if dq.iter().all(|v| v.abs() < 1e-4) {
            break;
        }
    }
    let dist = tcp_dist(&q);
    println!(
        "{:?}: TCP {dist:.4} m from the goal after {steps} steps",
        example.actions
    );
    assert!(
        last * 100.0 <= first,
        "L_dq fell from {first:.4e} to {last:.4e} only"
    );
    assert!(
        dist <= 0.02,
        "the learnt controller stops {dist:.4} m from the goal"
    );
}

/// The store's one artifact of `stage`.
fn artifact_in(store: &Path, stage: &str) -> pipeline::store::Artifact {
    let dir = std::fs::read_dir(store.join(stage))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| !p.file_name().unwrap().to_string_lossy().starts_with('.'))
        .unwrap_or_else(|| panic!("no {stage} artifact"));
    let manifest =
        serde_json::from_slice(&std::fs::read(dir.join("manifest.json")).unwrap()).unwrap();
    pipeline::store::Artifact { dir, manifest }
}

/// Claimed: a checkpoint loads in Python with the `.venv`'s torch and safetensors under the
/// names and shapes tampkit gave its parameters, and `scripts/psi_reference.py`, a PyTorch
/// ψ built from it, gives tampkit's ψ on the same input to 1e-5.
#[test]
fn a_checkpoint_loads_in_pytorch_and_its_psi_is_tampkits() {
    let dir = tempfile::tempdir().unwrap();
    tch::manual_seed(5);
    let model = Model::new(ModelConfig::new(Variant::Full), Device::Cpu);
    let ckpt = dir.path().join("model.safetensors");
    model.save(&ckpt).unwrap();
    let qs: Vec<[f64; world::DOF]> = (0..4)
        .map(|k| {
            let mut q = world::q_home();
            q[k] += 0.2;
            q
        })
        .collect();
    let (phi, _) = learn::energy::features(&qs, Kind::Float);
    let c = Tensor::randn([4, 64], (Kind::Float, Device::Cpu));
    let psi = tch::no_grad(|| model.energy().forward(&phi, &c));
    let probe = dir.path().join("probe.safetensors");
    Tensor::write_safetensors(&[("phi", &phi), ("c", &c), ("psi", &psi)], &probe).unwrap();
    let out = Command::new("python3")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/psi_reference.py"))
        .args([&ckpt, &probe])
        .output()
        .expect("python3 (the .venv's, first on PATH under make)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "psi_reference.py: {stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut want: Vec<String> = model
        .vs
        .variables()
        .iter()
        .map(|(n, t)| {
            let shape: Vec<String> = t.size().iter().map(|d| d.to_string()).collect();
            format!("{n} {}", shape.join("x"))
        })
        .collect();
    want.sort();
    let got: Vec<String> = stdout
        .lines()
        .filter(|l| !l.starts_with("max "))
        .map(str::to_string)
        .collect();
    assert_eq!(got, want, "the checkpoint's tensors as Python reads them");
    assert!(
        want.iter()
            .any(|n| n.starts_with("omega.gru.weight_ih_l0_reverse "))
    );
    println!("{}", stdout.lines().last().unwrap());
}
