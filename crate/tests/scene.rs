//! The scene's contracts: determinism (same seed, same hash; snapshot/restore), a real friction
//! grasp (the scripted pick lifts and holds the cube), IK accuracy, and joint limits.

use rapier3d::prelude::*;
use vla_lab::rng::Rng;
use vla_lab::scene::arm::hand_down;
use vla_lab::scene::kinematics::{self, IkConfig, LIMITS, N_JOINTS};
use vla_lab::scene::scripted::{self, Phase, PickScript, Scenario};
use vla_lab::scene::{Scene, check_action};

#[test]
fn the_same_seed_gives_the_same_hash_and_another_seed_another() {
    let a = scripted::rollout(Scenario::Pick, 11, 60).unwrap();
    let b = scripted::rollout(Scenario::Pick, 11, 60).unwrap();
    let c = scripted::rollout(Scenario::Pick, 12, 60).unwrap();
    assert_eq!(a.hash, b.hash);
    assert_ne!(a.hash, c.hash);
}

#[test]
fn restore_then_the_same_steps_gives_the_same_hash() {
    let mut scene = Scene::new(5);
    let mut script = PickScript::new(&scene, "red_cube").unwrap();
    for _ in 0..40 {
        let a = script.action(&scene.tcp_pose());
        scene.step(&a).unwrap();
    }
    let snap = scene.snapshot();
    let saved_script = script.clone();
    let run = |scene: &mut Scene, mut script: PickScript| {
        for _ in 0..60 {
            let a = script.action(&scene.tcp_pose());
            scene.step(&a).unwrap();
        }
        (scene.trajectory_hash(), scene.body("red_cube").unwrap().translation())
    };
    let first = run(&mut scene, saved_script.clone());
    scene.restore(&snap);
    let second = run(&mut scene, saved_script);
    assert_eq!(first.0, second.0, "hash after restore differs (cube at {:?} vs {:?})", first.1, second.1);
}

#[test]
fn the_scripted_pick_lifts_the_cube_and_holds_it_without_slipping() {
    for seed in [0, 1, 2] {
        let mut scene = Scene::new(seed);
        let start_z = scene.layout().object("red_cube").unwrap().position[2];
        let mut script = PickScript::new(&scene, "red_cube").unwrap();
        let mut hold_start: Option<(u64, Vector)> = None;
        let mut rel_end = Vector::ZERO;
        for _ in 0..260 {
            let a = script.action(&scene.tcp_pose());
            scene.step(&a).unwrap();
            let tcp = scene.tcp_pose();
            let rel = tcp.inverse_transform_point(scene.body("red_cube").unwrap().translation());
            if script.phase == Phase::Hold {
                let (t0, _) = *hold_start.get_or_insert((scene.tick(), rel));
                rel_end = rel;
                if scene.tick() - t0 >= 40 {
                    break;
                }
            }
        }
        let (t0, rel_start) = hold_start.unwrap_or_else(|| panic!("seed {seed}: the script never reached its hold phase"));
        assert!(scene.tick() - t0 >= 40, "seed {seed}: held only {} ticks", scene.tick() - t0);
        let z = scene.body("red_cube").unwrap().translation().z;
        assert!(z - start_z >= 0.10, "seed {seed}: cube rose only {:.3} m", z - start_z);
        // Held by the gripper and by nothing else: a finger touches it (by exact distance; often
        // both, but with rapier's soft contacts a squeezed cube can sit pressed into one pad with
        // the other a few millimetres off), and it touches no other body.
        assert!(scene.any_finger_touches("red_cube"), "seed {seed}: no finger touches the cube");
        let cube = scene.handle("red_cube").unwrap();
        for b in scene.named_bodies().iter().filter(|b| !b.name.starts_with("finger") && b.name != "red_cube") {
            assert!(!scene.touching(cube, b.handle), "seed {seed}: the held cube rests on `{}`", b.name);
        }
        let slip = (rel_end - rel_start).length();
        assert!(slip < 0.01, "seed {seed}: the cube slipped {slip:.4} m in the fingers over 2 s");
    }
}

#[test]
fn ik_reaches_reachable_targets_within_5_mm() {
    let mut rng = Rng::new(9);
    let cfg = IkConfig { iterations: 100, ..IkConfig::default() };
    for i in 0..200 {
        let p = Vector::new(rng.range(0.3, 0.65), rng.range(-0.3, 0.3), rng.range(0.03, 0.4));
        let target = Pose::from_parts(p, hand_down(rng.range(-1.2, 1.2)));
        let (q, err) = kinematics::solve(&Pose::identity(), &target, &kinematics::REST, &cfg);
        assert!(err < 0.005, "target {i} at {p:?}: IK error {err:.4} m (q = {q:?})");
    }
}

#[test]
fn the_arm_tracks_commanded_targets_within_5_mm_in_physics() {
    let mut scene = Scene::new(1);
    // Full-speed moves to four targets, then settle; the measured TCP must reach each.
    for goal in [Vector::new(0.5, 0.2, 0.25), Vector::new(0.35, -0.2, 0.15), Vector::new(0.6, 0.0, 0.35), Vector::new(0.45, 0.1, 0.1)] {
        for _ in 0..60 {
            let err = goal - scene.commanded_tcp().translation;
            let step = err / vla_lab::scene::arm::LIN_STEP;
            let s = if step.length() > 1.0 { 1.0 / step.length() } else { 1.0 };
            scene.step(&[step.x * s, step.y * s, step.z * s, 0.0, 0.0, 0.0, 0.0]).unwrap();
        }
        let off = (scene.tcp_pose().translation - goal).length();
        assert!(off < 0.005, "TCP {:?} is {off:.4} m from {goal:?}", scene.tcp_pose().translation);
    }
}

#[test]
fn joint_limits_are_never_exceeded_under_random_actions() {
    let mut scene = Scene::new(2);
    let mut rng = Rng::new(4);
    let mut a = [0.0f32; 7];
    for t in 0..400 {
        // Random actions held for 10 ticks each, so the arm reaches its workspace edges and
        // its wrist limits: full-scale translations, yaw and grip; roll and pitch at a third of
        // full scale (tumbling the hand into the table scrapes the fingers along it, which tests
        // the contact solver, not the controller).
        if t % 10 == 0 {
            for (k, v) in a.iter_mut().enumerate() {
                let scale = if k == 3 || k == 4 { 0.33 } else { 1.0 };
                *v = rng.range(-1.0, 1.0) * scale;
            }
        }
        scene.step(&a).unwrap();
        let q = scene.joint_positions();
        for j in 0..N_JOINTS {
            assert!(
                // rapier enforces limits as stabilised velocity constraints: a hard stop under
                // load sinks in by at most a few milliradians, as contacts do by millimetres.
                q[j] >= LIMITS[j][0] - 5e-3 && q[j] <= LIMITS[j][1] + 5e-3,
                "tick {t}: joint {} at {} outside {:?}",
                j + 1,
                q[j],
                LIMITS[j]
            );
        }
        let f = scene.finger_positions();
        assert!(f.iter().all(|&x| (-1e-3..=0.041).contains(&x)), "tick {t}: fingers at {f:?}");
    }
}

#[test]
fn bad_actions_are_refused_with_a_message_that_names_them() {
    let err = check_action(&[0.0; 6]).unwrap_err().to_string();
    assert!(err.contains("expected 7 numbers"), "{err}");
    let err = check_action(&[0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap_err().to_string();
    assert!(err.contains("element 1"), "{err}");
    assert_eq!(check_action(&[3.0, -3.0, 0.0, 0.0, 0.0, 0.0, 1.0]).unwrap()[..2], [1.0, -1.0]);
    let mut scene = Scene::new(0);
    assert!(scene.step(&[1.0; 3]).is_err());
    assert_eq!(scene.tick(), 0, "a refused action must not advance the scene");
}

#[test]
fn unknown_scenarios_are_refused() {
    let err = "push".parse::<Scenario>().unwrap_err().to_string();
    assert!(err.contains("push") && err.contains("pick"), "{err}");
}

#[test]
fn the_policy_image_is_deterministic_and_not_blank() {
    let scene = Scene::new(3);
    let mut r = vla_lab::observe::Renderer::new(64, 64);
    let a = r.render(&scene);
    let b = r.render(&scene);
    assert_eq!(a, b);
    assert_eq!(a.rgb.len(), 64 * 64 * 3);
    let distinct: std::collections::BTreeSet<[u8; 3]> = a.rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(distinct.len() > 8, "only {} distinct colours: the image is nearly blank", distinct.len());
    // The red cube is in view: some pixels are strongly red.
    let red = a.rgb.chunks_exact(3).filter(|p| p[0] > 120 && p[1] < 60 && p[2] < 60).count();
    assert!(red > 3, "the red cube is not visible ({red} red pixels)");
}

/// Random and adversarial actions (the arm driven down onto every object at full speed with the
/// gripper closed, then swept sideways low over the table, spinning the hand) on layouts of every
/// suite: the physics never diverges. Before the fix it did, two ways: an object pressed hard was
/// ejected through the table (`white_can`, Object task 0 init 0), and an object swept off the
/// table's edge fell out of the world (`plate`, Spatial task 4 init 17). Continuous collision
/// detection on the free objects cures the first, the floor under the table the second.
#[test]
fn random_and_adversarial_actions_never_make_the_physics_diverge() {
    use vla_lab::tasks::{Suite, find};
    let mut rng = Rng::new(41);
    for suite in Suite::ALL {
        for (task, init) in [(0, 0), (4, 17), (8, 33)] {
            let layout = find(suite, task).unwrap().instance(init).unwrap().layout;
            // Random: uniform actions, the gripper at random each tick.
            let mut scene = Scene::with_layout(layout.clone());
            for t in 0..220 {
                let a: Vec<f32> = (0..7).map(|_| rng.range(-1.0, 1.0)).collect();
                scene.step(&a).unwrap_or_else(|e| panic!("{suite:?} task {task} init {init}, random tick {t}: {e}"));
            }
            // Adversarial: over each object, then straight down at full speed, closed, pressing;
            // then a full-speed sideways sweep low over the table, spinning the hand.
            let mut scene = Scene::with_layout(layout);
            let objects: Vec<_> = scene.named_bodies().iter().filter(|b| b.kind.is_some()).map(|b| b.handle).collect();
            for (k, &o) in objects.iter().enumerate() {
                let p = scene.bodies()[o].translation();
                for t in 0..70 {
                    let tcp = scene.tcp_pose().translation;
                    let (dx, dy) = ((p.x - tcp.x) / 0.015, (p.y - tcp.y) / 0.015);
                    let a = if t < 25 { [dx.clamp(-1.0, 1.0), dy.clamp(-1.0, 1.0), 0.5, 0.0, 0.0, 0.0, -1.0] } else { [0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0] };
                    scene.step(&a).unwrap_or_else(|e| panic!("{suite:?} task {task} init {init}, pressing object {k} tick {t}: {e}"));
                }
                let side = if k % 2 == 0 { 1.0 } else { -1.0 };
                for t in 0..40 {
                    let a = [0.3 * side, side, -1.0, 0.0, 0.0, 1.0, if t % 10 < 5 { 1.0 } else { -1.0 }];
                    scene.step(&a).unwrap_or_else(|e| panic!("{suite:?} task {task} init {init}, sweeping after object {k} tick {t}: {e}"));
                }
            }
            for b in scene.named_bodies().iter().filter(|b| b.kind.is_some()) {
                let z = scene.bodies()[b.handle].translation().z;
                // Pushed off the table's edge, an object may rest on a floor below it; it never
                // falls through the table or out of the world.
                assert!(z > -1.0, "{suite:?} task {task}: {} ended at z {z}", b.name);
            }
        }
    }
}
