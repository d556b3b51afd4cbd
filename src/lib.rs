//! `dataflow`: the application. It composes the product's operators into one [`registry`] and
//! mounts the runtime's commands (`dataflow-runtime`) beside the benchmarks (`dataflow-bench`);
//! the binary is a thin `main` around [`cli::main`].

pub mod cli;

/// Every built-in operator of the product: what `dataflow operators` lists and graphs may use.
pub fn registry() -> dataflow_api::Registry {
    let mut r = dataflow_api::Registry::new();
    dataflow_perception::register(&mut r);
    dataflow_projection::register(&mut r);
    dataflow_planner::register(&mut r);
    dataflow_vlm::register(&mut r);
    dataflow_kinematics::register(&mut r);
    dataflow_episode::register(&mut r);
    dataflow_ros2::register(&mut r);
    dataflow_bench::register(&mut r);
    r
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_product_registry_has_no_test_operator() {
        let names: Vec<_> = super::registry().names().collect();
        assert!(names.len() >= 15, "{names:?}");
        assert!(names.iter().all(|n| !n.starts_with("test-")), "{names:?}");
    }
}
