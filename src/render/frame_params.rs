//! [`FrameParams`]: the per-frame camera and image parameters every render pass reads, the Rust
//! side of `glsl/lib/frame_params.glsl`'s `FrameParams` (std430). The unit test below holds it
//! against the struct as every pass that declares it compiled it (names, order, offsets, size).

crate::gpu_struct! {
    /// `glsl/lib/frame_params.glsl`'s `FrameParams`: one member per GLSL member, same names.
    #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct FrameParams as "FrameParams" {
        /// World → camera rotation rows (xyz) and translation (w).
        w2c_row0: [f32; 4],
        w2c_row1: [f32; 4],
        w2c_row2: [f32; 4],
        /// Camera centre in world space (xyz).
        centre: [f32; 4],
        /// fx, fy, cx, cy.
        focal: [f32; 4],
        /// near, 1.3 tan(fov_x / 2), 1.3 tan(fov_y / 2), 2D low-pass.
        clip: [f32; 4],
        /// Background rgb; w unused.
        background: [f32; 4],
        /// width, height, tiles_x, tiles_y.
        image: [u32; 4],
        /// Gaussians, active SH degree, SH coefficients per Gaussian, channels.
        counts: [u32; 4],
        /// x: 1 = antialiased (the opacity compensation of the 2D filter, 3DGS only); y: 1 = the
        /// scene's `filter_3d` attribute is bound (Mip-Splatting's 3D filter); z: the camera
        /// model (`CameraModel::code`: 0 pinhole, 1 orthographic, 2 fisheye); w 0.
        modes: [u32; 4],
        /// The fisheye's k1..k4 (zero for the other models).
        distortion: [f32; 4],
    }
}

#[cfg(test)]
mod tests {
    use super::FrameParams;

    /// Every pass that reads `FrameParams` has the Rust struct's layout.
    #[test]
    fn frame_params_match_every_pass() {
        let mut users = Vec::new();
        for shader in crate::shaders::ALL {
            let checked = crate::vk::check_gpu_struct::<FrameParams>(shader.name, shader.spirv).unwrap();
            if checked > 0 {
                users.push(shader.name);
            }
        }
        for expected in ["project", "project_2dgs", "sh_color", "emit_intersections", "blend", "blend_2dgs"] {
            assert!(users.contains(&expected), "{expected} not among the passes with FrameParams: {users:?}");
        }
        for expected in ["blend_backward", "blend_2dgs_backward", "sh_backward", "project_backward"] {
            assert!(users.contains(&expected), "{expected} not among the passes with FrameParams: {users:?}");
        }
    }

    /// A mirror with a member out of place is caught.
    #[test]
    fn a_wrong_mirror_is_refused() {
        crate::gpu_struct! {
            #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
            struct Swapped as "FrameParams" {
                w2c_row0: [f32; 4],
                w2c_row1: [f32; 4],
                w2c_row2: [f32; 4],
                focal: [f32; 4],
                centre: [f32; 4],
                clip: [f32; 4],
                background: [f32; 4],
                image: [u32; 4],
                counts: [u32; 4],
            }
        }
        let project = crate::shaders::PROJECT;
        let err = crate::vk::check_gpu_struct::<Swapped>(project.name, project.spirv).unwrap_err();
        assert!(err.to_string().contains("FrameParams"), "{err}");
    }
}
