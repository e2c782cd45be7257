//! The bindings of the renderer's passes, forward and backward ([`crate::bindings!`]): field
//! order is the binding index, the strings are the GLSL block names; building a pass for one of
//! these checks them against the SPIR-V. Where a 3DGS pass and its 2DGS twin share a buffer it
//! has the same binding in both.

crate::bindings! {
    /// glsl/render/project.comp.
    pub(super) struct ProjectBindings {
        params: "Params",
        means: "Means",
        log_scales: "LogScales",
        quats: "Quats",
        opacity_logits: "OpacityLogits",
        depths: "Depths",
        means2d: "Means2d",
        conic_opacity: "ConicOpacity",
        radii: "Radii",
        tile_rects: "TileRects",
        tiles_touched: "TilesTouched",
        cull_reasons: "CullReasons",
        depth_keys_lo: "DepthKeysLo",
        filter_3d: "Filter3d",
    }
}

crate::bindings! {
    /// glsl/render/project_2dgs.comp: project's bindings (conic_opacity holding the surfel's
    /// normal and opacity) plus the ray-splat transforms.
    pub(super) struct Project2dgsBindings {
        params: "Params",
        means: "Means",
        log_scales: "LogScales",
        quats: "Quats",
        opacity_logits: "OpacityLogits",
        depths: "Depths",
        means2d: "Means2d",
        normal_opacity: "NormalOpacity",
        radii: "Radii",
        tile_rects: "TileRects",
        tiles_touched: "TilesTouched",
        cull_reasons: "CullReasons",
        depth_keys_lo: "DepthKeysLo",
        transforms: "Transforms",
    }
}

crate::bindings! {
    /// glsl/render/sh_color.comp.
    pub(super) struct ShColorBindings {
        params: "Params",
        means: "Means",
        sh: "Sh",
        depths: "Depths",
        tiles_touched: "TilesTouched",
        radii: "Radii",
        cull_reasons: "CullReasons",
        features: "Features",
        clamped_mask: "ClampedMask",
        depth_keys: "DepthKeys",
        depth_ids: "DepthIds",
    }
}

crate::bindings! {
    /// glsl/render/emit_intersections.comp.
    pub(super) struct EmitBindings {
        params: "Params",
        depth_ids: "DepthIds",
        tiles_touched: "TilesTouched",
        isect_offsets: "IsectOffsets",
        tile_rects: "TileRects",
        isect_tile_keys: "IsectTileKeys",
        isect_gaussian_ids: "IsectGaussianIds",
    }
}

crate::bindings! {
    /// glsl/render/tile_ranges.comp.
    pub(super) struct TileRangesBindings {
        isect_tile_keys: "IsectTileKeys",
        tile_ranges: "TileRanges",
    }
}

crate::bindings! {
    /// glsl/render/isect_wrap_check.comp.
    pub(super) struct IsectWrapCheckBindings {
        tiles_touched_sorted: "TilesTouchedSorted",
        isect_offsets: "IsectOffsets",
        count: "Count",
    }
}

crate::bindings! {
    /// glsl/render/blend.comp.
    pub(super) struct BlendBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        conic_opacity: "ConicOpacity",
        depths: "Depths",
        features: "Features",
        out_color: "OutColor",
        out_alpha: "OutAlpha",
        out_depth: "OutDepth",
        out_median_depth: "OutMedianDepth",
        out_n_contrib: "OutNContrib",
        out_final_t: "OutFinalT",
        out_depth_sums: "OutDepthSums",
    }
}

crate::bindings! {
    /// glsl/render/blend_2dgs.comp.
    pub(super) struct Blend2dgsBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        normal_opacity: "NormalOpacity",
        transforms: "Transforms",
        features: "Features",
        out_color: "OutColor",
        out_alpha: "OutAlpha",
        out_depth: "OutDepth",
        out_median_depth: "OutMedianDepth",
        out_n_contrib: "OutNContrib",
        out_final_t: "OutFinalT",
        out_normal_distortion: "OutNormalDistortion",
        out_median_contrib: "OutMedianContrib",
        out_state: "OutState",
        out_depth_sums: "OutDepthSums",
    }
}

crate::bindings! {
    /// glsl/backward/blend_backward.comp and blend_backward_cas.comp (isect_partials: the
    /// deterministic mode's output; any buffer in the others).
    pub(super) struct BlendBackwardBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        conic_opacity: "ConicOpacity",
        depths: "Depths",
        features: "Features",
        n_contrib: "NContrib",
        final_t: "FinalT",
        grad_rgb: "GradRgb",
        grad_depth: "GradDepth",
        grad_alpha: "GradAlpha",
        grad2d: "Grad2d",
        isect_partials: "IsectPartials",
        depth_sums: "DepthSums",
    }
}

crate::bindings! {
    /// glsl/backward/blend_2dgs_backward.comp and blend_2dgs_backward_cas.comp: the 3DGS
    /// pass's bindings 0-13 (normal_opacity and transforms in place of conic_opacity and
    /// depths), then the surfel inputs.
    pub(super) struct Blend2dgsBackwardBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        normal_opacity: "NormalOpacity",
        transforms: "Transforms",
        features: "Features",
        n_contrib: "NContrib",
        final_t: "FinalT",
        grad_rgb: "GradRgb",
        grad_depth: "GradDepth",
        grad_alpha: "GradAlpha",
        grad2d: "Grad2d",
        isect_partials: "IsectPartials",
        surfel_state: "SurfelState",
        grad_normal: "GradNormal",
        grad_distortion: "GradDistortion",
        median_contrib: "MedianContrib",
        grad_median_depth: "GradMedianDepth",
        depth_sums: "DepthSums",
    }
}

crate::bindings! {
    /// glsl/primitives/iota_u32.comp.
    pub(super) struct IotaBindings {
        dst: "Dst",
    }
}

crate::bindings! {
    /// glsl/backward/backward_reduce.comp.
    pub(super) struct BackwardReduceBindings {
        sorted_gids: "SortedGids",
        sorted_isect: "SortedIsect",
        isect_partials: "IsectPartials",
        grad2d: "Grad2d",
    }
}

crate::bindings! {
    /// glsl/backward/sh_backward.comp.
    pub(super) struct ShBackwardBindings {
        params: "Params",
        means: "Means",
        sh: "Sh",
        tiles_touched: "TilesTouched",
        clamped_mask: "ClampedMask",
        grad2d: "Grad2d",
        grad_sh: "GradSh",
        grad_means: "GradMeans",
    }
}

crate::bindings! {
    /// glsl/backward/project_backward.comp.
    pub(super) struct ProjectBackwardBindings {
        params: "Params",
        means: "Means",
        log_scales: "LogScales",
        quats: "Quats",
        conic_opacity: "ConicOpacity",
        radii: "Radii",
        tiles_touched: "TilesTouched",
        grad2d: "Grad2d",
        grad_means: "GradMeans",
        grad_log_scales: "GradLogScales",
        grad_quats: "GradQuats",
        grad_opacity_logits: "GradOpacityLogits",
        grad2d_accum: "Grad2dAccum",
        absgrad_accum: "AbsgradAccum",
        visible_count: "VisibleCount",
        max_radii: "MaxRadii",
        opacity_logits: "OpacityLogits",
        filter_3d: "Filter3d",
        step_gate: "StepGate",
    }
}

crate::bindings! {
    /// glsl/backward/project_2dgs_backward.comp: project_backward's bindings with the surfel's
    /// normal_opacity and transforms at 4 and 6.
    pub(super) struct Project2dgsBackwardBindings {
        params: "Params",
        means: "Means",
        log_scales: "LogScales",
        quats: "Quats",
        normal_opacity: "NormalOpacity",
        radii: "Radii",
        transforms: "Transforms",
        grad2d: "Grad2d",
        grad_means: "GradMeans",
        grad_log_scales: "GradLogScales",
        grad_quats: "GradQuats",
        grad_opacity_logits: "GradOpacityLogits",
        grad2d_accum: "Grad2dAccum",
        absgrad_accum: "AbsgradAccum",
        visible_count: "VisibleCount",
        max_radii: "MaxRadii",
        step_gate: "StepGate",
    }
}

crate::bindings! {
    /// glsl/render/blend_features.comp (render/feature_pass.glsl after the 3DGS splat data).
    pub(super) struct BlendFeaturesBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        conic_opacity: "ConicOpacity",
        features: "Features",
        feature_background: "FeatureBackground",
        out_features: "OutFeatures",
    }
}

crate::bindings! {
    /// glsl/render/blend_2dgs_features.comp (render/feature_pass.glsl after the surfel data).
    pub(super) struct Blend2dgsFeaturesBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        normal_opacity: "NormalOpacity",
        transforms: "Transforms",
        features: "Features",
        feature_background: "FeatureBackground",
        out_features: "OutFeatures",
    }
}

crate::bindings! {
    /// glsl/backward/blend_features_backward.comp and blend_features_backward_cas.comp
    /// (isect_partials: the deterministic mode's output; any buffer in the others).
    pub(super) struct BlendFeaturesBackwardBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        conic_opacity: "ConicOpacity",
        features: "Features",
        n_contrib: "NContrib",
        final_t: "FinalT",
        grad_features: "GradFeatures",
        feature_background: "FeatureBackground",
        feature_records: "FeatureRecords",
        isect_partials: "IsectPartials",
    }
}

crate::bindings! {
    /// glsl/backward/blend_2dgs_features_backward.comp and blend_2dgs_features_backward_cas.comp.
    pub(super) struct Blend2dgsFeaturesBackwardBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        normal_opacity: "NormalOpacity",
        transforms: "Transforms",
        features: "Features",
        n_contrib: "NContrib",
        final_t: "FinalT",
        grad_features: "GradFeatures",
        feature_background: "FeatureBackground",
        feature_records: "FeatureRecords",
        isect_partials: "IsectPartials",
    }
}

crate::bindings! {
    /// glsl/backward/feature_records.comp.
    pub(super) struct FeatureRecordsBindings {
        feature_records: "FeatureRecords",
        grad2d: "Grad2d",
        grad_features: "GradFeatures",
    }
}

crate::bindings! {
    /// glsl/render/contributors.comp (render/contributor_pass.glsl after the 3DGS splat data).
    pub(super) struct ContributorsBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        conic_opacity: "ConicOpacity",
        out_contrib_ids: "OutContribIds",
        out_contrib_weights: "OutContribWeights",
    }
}

crate::bindings! {
    /// glsl/render/contributors_2dgs.comp (render/contributor_pass.glsl after the surfel data).
    pub(super) struct Contributors2dgsBindings {
        params: "Params",
        tile_ranges: "TileRanges",
        isect_gaussian_ids: "IsectGaussianIds",
        means2d: "Means2d",
        normal_opacity: "NormalOpacity",
        transforms: "Transforms",
        out_contrib_ids: "OutContribIds",
        out_contrib_weights: "OutContribWeights",
    }
}
