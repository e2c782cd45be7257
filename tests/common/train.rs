//! Training-test scaffolding shared by tests/train.rs and tests/train2dgs.rs: the small lego
//! dataset, a per-binary output folder and an observer that records every step.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use vksplat::dataset::{load_dataset, Dataset, DatasetOptions};
use vksplat::train::{StepInfo, TrainObserver};

pub const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

/// The lego subset at downscale 8 (100×100 views).
pub fn lego() -> Dataset {
    let opts = DatasetOptions { downscale: 8, ..Default::default() };
    load_dataset(format!("{DATA}/nerf-synthetic-lego-subset"), &opts).unwrap()
}

/// A fresh (removed) output folder for test `name` of this test binary and process.
pub fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vksplat-{}-{name}-{}", env!("CARGO_CRATE_NAME"), std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Records every step; raises `stop_at.1` at iteration `stop_at.0` (a Ctrl-C stand-in).
#[derive(Default)]
pub struct Record {
    pub steps: Vec<StepInfo>,
    pub stop_at: Option<(u32, Arc<AtomicBool>)>,
}

impl TrainObserver for Record {
    fn step(&mut self, info: &StepInfo) {
        self.steps.push(*info);
        if let Some((at, flag)) = &self.stop_at {
            if info.iteration == *at {
                flag.store(true, Ordering::SeqCst);
            }
        }
    }
}
