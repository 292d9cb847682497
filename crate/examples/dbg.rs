use vla_lab::scene::{Scene, scripted::PickScript};
fn main() {
    let seed: u64 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(0);
    let mut s = Scene::new(seed);
    let mut sc = PickScript::new(&s, "red_cube").unwrap();
    for o in &s.layout().objects { println!("{} {:?} yaw {}", o.name, o.position, o.yaw); }
    for t in 0..200 {
        let tcp = s.tcp_pose();
        let a = sc.action(&tcp);
        if let Err(e) = s.step(&a) { println!("{e}"); break; }
        if t == 199 { for b in s.named_bodies() { for f in 0..2 { let fh = s.named_bodies().iter().find(|x| x.name == ["finger_left","finger_right"][f]).unwrap().handle; if s.bodies_in_contact(fh, b.handle) { println!("finger {f} touches {}", b.name); } } } }
        if t % 10 == 0 || t > 190 {
            let c = s.body("red_cube").unwrap().translation();
            println!("t={t} {:?} tcp={:.3?} cmd={:.3?} cube={:.3?} f={:.4?} touch={} a={:.2?}", sc.phase, tcp.translation, s.commanded_tcp().translation, c, s.finger_positions(), s.fingers_touch("red_cube"), a);
        }
    }
}
#[allow(dead_code)]
fn unused() {}
