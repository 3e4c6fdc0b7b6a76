//! `protocol/ros/dropj_msgs` is a real ROS 2 package: its `package.xml` and `CMakeLists.txt`
//! declare every other package its `.msg` files use (a missing one fails `colcon build` on a
//! ROS 2 machine, which this project cannot run), and the package is named as the type names the
//! bridge puts on DDS (`dropj_msgs::msg::dds_::…`).

use std::collections::BTreeSet;

#[test]
fn the_package_declares_every_package_its_messages_use() {
    let dir = format!(
        "{}/../../protocol/ros/dropj_msgs",
        env!("CARGO_MANIFEST_DIR")
    );
    let package = std::fs::read_to_string(format!("{dir}/package.xml")).expect("package.xml");
    let cmake = std::fs::read_to_string(format!("{dir}/CMakeLists.txt")).expect("CMakeLists.txt");
    assert!(package.contains("<name>dropj_msgs</name>"));
    assert!(package.contains("<member_of_group>rosidl_interface_packages</member_of_group>"));
    assert!(cmake.contains("project(dropj_msgs)"));
    assert!(cmake.contains("rosidl_generate_interfaces("));
    let mut used = BTreeSet::new();
    for entry in std::fs::read_dir(format!("{dir}/msg")).expect("msg/") {
        let text = std::fs::read_to_string(entry.expect("entry").path()).expect("msg text");
        for line in text.lines().map(str::trim) {
            if line.starts_with('#') || line.is_empty() {
                continue;
            }
            let ty = line.split_whitespace().next().unwrap_or_default();
            if let Some((pkg, _)) = ty.split_once('/') {
                used.insert(pkg.to_string());
            }
        }
    }
    assert!(
        used.contains("std_msgs"),
        "the messages use std_msgs/Header"
    );
    for pkg in &used {
        assert!(
            package.contains(&format!("<depend>{pkg}</depend>")),
            "package.xml lacks <depend>{pkg}</depend>"
        );
        assert!(
            cmake.contains(&format!("find_package({pkg} REQUIRED)")),
            "CMakeLists.txt lacks find_package({pkg} REQUIRED)"
        );
    }
}
