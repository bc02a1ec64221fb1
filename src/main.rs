fn main() {
    let m = mujoco_rs::prelude::MjModel::from_xml_string("<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>").unwrap();
    let mut d = mujoco_rs::prelude::MjData::new(&m);
    d.step();
    let t = tch::Tensor::from_slice(&[1.0f32, 2.0]);
    println!("{:?} {}", d.qpos(), t.sum(tch::Kind::Float).double_value(&[]));
}
