//! Skeleton-driven avatars (issue 12): the monocular avatar dataset ([`dataset`]), a tool that
//! films a rigged glTF into one ([`synth`]) and the trainer of canonical Gaussians skinned per
//! frame ([`train`]) with an optional structure-aware decoder of feature planes and an MLP
//! ([`decoder`]) and a body part (the hands) trained with its own Gaussians, decoder and loss
//! weight ([`part`]). The rigs and the skinning kernels are [`crate::rig`] and
//! [`crate::kernels::Skinning`].

pub mod checkpoint;
pub mod dataset;
pub mod decoder;
pub mod part;
pub mod pose;
pub mod synth;
pub mod train;

pub use checkpoint::{AvatarCheckpoint, AVATAR_CHECKPOINT};
pub use dataset::{AvatarDataset, AvatarFrame, FrameSplit, AVATAR_JSON};
pub use decoder::{
    load_part_decoder, save_decoders, DecoderConfig, DecoderModel, DecoderScales, GpuDecoder, PlaneKind, DECODER_NPZ,
};
pub use part::{BodyPart, PartConfig, PartSpec};
pub use synth::{make_avatar_dataset, render_skinned_mesh, SynthOptions, SynthSummary};
pub use train::{
    evaluate_avatar, part_box_psnr, train_avatar, train_avatar_until, AvatarConfig, AvatarModel, AvatarResult,
    AvatarSteps, CanonicalAdam, GpuAvatar, SKIN_NPZ,
};
