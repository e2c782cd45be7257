//! Training and evaluation on top of the renderer: metrics, evaluation of a scene on a
//! dataset's views, scene initialisation from points, learning-rate schedules, feature
//! distillation (`features`), identity training with object masks (`identity`, Gaussian Grouping).

pub mod adapt;
pub mod checkpoint;
pub mod densify;
pub mod depth;
pub mod eval;
pub mod extract;
pub mod features;
pub mod filter_3d;
pub mod identity;
pub mod identity_3d;
pub mod init;
pub mod lift;
pub mod mcmc;
pub mod metrics;
pub mod outdir;
pub mod output;
pub mod resume;
pub mod schedule;
pub mod segment;
pub mod step;
pub mod trainer;

pub use checkpoint::Checkpoint;
pub use densify::{Densifier, DensifyParams, DensifyReport, DensifyStats};
pub use eval::{eval_image_name, evaluate, evaluate_with_images, find_scene_ply, EvalOptions, EvalReport, ViewMetrics};
pub use features::{
    check_feature_targets, load_feature_decoder, load_feature_targets, save_feature_decoder, FeatureTraining,
    FEATURE_DECODER_FILE,
};
pub use identity::{
    initial_identity, load_classifier, load_object_masks, load_view_object_mask, save_classifier, IdentityTraining,
    ObjectMask, ObjectMasks, CLASSIFIER_FILE,
};
pub use init::{scene_from_points, surfels_from_points};
pub use mcmc::{Mcmc, McmcParams, McmcReport, McmcTraining};
pub use metrics::{psnr, psnr_masked};
pub use outdir::{inspect_output_dir, plan_output_dir, prepare_output_dir, EarlierRun, OutputPlan, OutputPolicy};
pub use output::{write_cameras, write_cfg_args, write_point_cloud, write_point_cloud_as};
pub use resume::{check_resume, dataset_identity, ResumeState};
pub use schedule::ExponentialLr;
pub use segment::{
    evaluate_segmentation, id_colors, read_ids_for_test, save_ids_png, segment, segmentation_metrics, Segmentation,
    SegmentationEval, SegmentationMetrics,
};
pub use step::{
    McmcStep, StepFeatureTarget, StepResult, StepView, SurfaceStep, TrainStep, CLASSIFIER_GROUP, DECODER_GROUP,
};
pub use trainer::{train, Quiet, StepInfo, TrainConfig, TrainObserver, TrainProfile, TrainSummary};
