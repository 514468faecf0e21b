use nonaped_capture::{RobotParams, SimRobot, ValveSchedule};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let word = u32::from_str_radix(&args[1], 16).unwrap();
    let mut params = RobotParams::default();
    if let Some(path) = args.get(2) { params = RobotParams::from_toml_file(path.as_ref()).unwrap(); }
    let robot = SimRobot::new(params).unwrap();
    let t = std::time::Instant::now();
    let trial = robot.simulate(&ValveSchedule::new(vec![word; 210]).unwrap());
    let el = t.elapsed();
    match trial {
        Err(e) => println!("error {e}"),
        Ok(trial) => {
            for s in trial.samples.iter().step_by(10) {
                let c = s.center_of_mass_m;
                let e: Vec<String> = s.actuator_extension_m.iter().map(|e| format!("{:5.1}", e*1e3)).collect();
                let f: String = s.foot_contact.iter().map(|&b| if b {'1'} else {'0'}).collect();
                println!("{:3} com {:7.4} {:7.4} {:7.4} feet {f} ext {}", s.step, c[0], c[1], c[2], e.join(" "));
            }
        }
    }
    println!("elapsed {:?}", el);
}
