//! `vksplat view`: an interactive window on a scene, built the way an application embeds
//! vksplat. It creates its own instance, surface, device and queue ([`device`]), hands them to
//! vksplat with [`Context::from_external`], and records each frame into its own command
//! buffer ([`frame`]: `Renderer::record_frame`, the present pass, its copy into the swapchain
//! image), with its own semaphores and fence. Orbit and fly cameras and the scene's
//! cameras.json views ([`controls`]); the window title shows the frame time.
//!
//! Keys: drag = orbit / look, right- or middle-drag = pan, wheel = zoom (fly: speed),
//! W A S D Q E = move, Tab = orbit ⇄ fly, N / P (→ / ←) = next / previous cameras.json view,
//! 1–9 = view k, R = back to the first camera, Esc = quit.

mod controls;
mod device;
mod frame;
mod swapchain;

use std::collections::HashSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

pub use controls::{CameraRig, Mode};

use winit::application::ApplicationHandler;
use winit::dpi::PhysicalSize;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{KeyCode, PhysicalKey};
use winit::window::{Window, WindowId};

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::io::NamedCamera;
use crate::render::{GpuScene, RenderOptions};
use crate::scene::{GaussianScene, SplatKind};
use crate::vk::{Context, ContextOptions};
use device::WindowDevice;
use frame::{FrameGpu, FrameSync};
use swapchain::Swapchain;

/// What to show and how.
pub struct ViewOptions {
    pub scene: GaussianScene,
    pub kind: SplatKind,
    /// Shown in the window title (the scene's file name).
    pub title: String,
    /// Views to jump to (a cameras.json), possibly empty.
    pub cameras: Vec<NamedCamera>,
    /// Start at this view of `cameras` (else an orbit view framing the scene).
    pub start_view: Option<usize>,
    /// The first camera when there is no start view (the window's first size is its size).
    pub orbit: Camera,
    /// Window size in pixels (default: the start view's image size, or the orbit camera's).
    pub size: Option<(u32, u32)>,
    pub render: RenderOptions,
    /// Stop after this many complete frames (tests, benchmarks); `None`: until closed.
    pub frames: Option<u64>,
    /// After the last frame, write the window's image as an 8-bit RGB PNG (needs `frames`).
    pub screenshot: Option<PathBuf>,
    /// Present with FIFO (vsync); else MAILBOX / IMMEDIATE where the surface has them.
    pub vsync: bool,
    /// Validation layer, device choice and fence timeout.
    pub context: ContextOptions,
}

/// What a viewing session measured.
#[derive(Clone, Debug, Default)]
pub struct ViewReport {
    pub device: String,
    pub frames: u64,
    /// Median wall time from one frame's start to the next's (ms).
    pub median_frame_ms: f64,
    /// Median GPU time of a frame's passes (ms), where the queue has timestamps.
    pub median_gpu_ms: Option<f64>,
    /// The window size of the last frame.
    pub size: (u32, u32),
}

/// Opens the window and runs until it is closed (or `frames` are done). Must be called on the
/// main thread (winit's rule on most platforms), once per process.
pub fn run(options: ViewOptions) -> Result<ViewReport> {
    if options.screenshot.is_some() && options.frames.is_none() {
        return Err(Error::InvalidArgument("a screenshot needs a frame count (--frames N)".into()));
    }
    if let Some(v) = options.start_view {
        if v >= options.cameras.len() {
            return Err(Error::InvalidArgument(format!(
                "view {v}: the cameras hold {} views (0..{})",
                options.cameras.len(),
                options.cameras.len().saturating_sub(1)
            )));
        }
    }
    if let Some((w, h)) = options.size {
        if !(1..=16384).contains(&w) || !(1..=16384).contains(&h) {
            return Err(Error::InvalidArgument(format!("window size {w}x{h}: each side must be 1..=16384")));
        }
    }
    let event_loop = EventLoop::new().map_err(|e| {
        Error::Window(format!(
            "cannot open a window: {e} (is DISPLAY or WAYLAND_DISPLAY set? Without a display, run under Xvfb: \
             xvfb-run vksplat view ...)"
        ))
    })?;
    event_loop.set_control_flow(ControlFlow::Poll);
    let mut app = App { options, running: None, error: None, report: ViewReport::default(), stats: Stats::default() };
    event_loop.run_app(&mut app).map_err(|e| Error::Window(format!("event loop: {e}")))?;
    // Everything on the device goes before the event loop does.
    app.running = None;
    if let Some(e) = app.error {
        return Err(e);
    }
    app.report.frames = app.stats.frames;
    app.report.median_frame_ms = median(&app.stats.all_frame_ms).unwrap_or(0.0);
    app.report.median_gpu_ms = median(&app.stats.all_gpu_ms);
    Ok(app.report)
}

fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    Some(s[s.len() / 2])
}

#[derive(Default)]
struct Stats {
    frames: u64,
    last_start: Option<Instant>,
    recent_frame_ms: Vec<f64>,
    recent_gpu_ms: Vec<f64>,
    all_frame_ms: Vec<f64>,
    all_gpu_ms: Vec<f64>,
    last_title: Option<Instant>,
}

/// Mouse and key state between events.
#[derive(Default)]
struct Input {
    cursor: Option<(f64, f64)>,
    rotating: bool,
    panning: bool,
    held: HashSet<KeyCode>,
}

/// Everything that lives while the window is open. Field order is drop order (after
/// `Running::drop` waits for the device): vksplat's objects, the frame objects, the swapchain,
/// the device, the window.
struct Running {
    gpu: FrameGpu,
    sync: FrameSync,
    swapchain: Option<Swapchain>,
    device: WindowDevice,
    window: Window,
    rig: CameraRig,
    first_rig: CameraRig,
    view_index: Option<usize>,
    input: Input,
    recreate: bool,
}

impl Drop for Running {
    fn drop(&mut self) {
        // SAFETY: waiting for the device (which all fields below are made on) to finish.
        let _ = unsafe { self.device.device.device_wait_idle() };
    }
}

struct App {
    options: ViewOptions,
    running: Option<Running>,
    error: Option<Error>,
    report: ViewReport,
    stats: Stats,
}

impl App {
    fn start(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        let o = &self.options;
        let start_camera = match o.start_view {
            Some(v) => o.cameras[v].camera,
            None => o.orbit,
        };
        let (w, h) = o.size.unwrap_or((start_camera.width, start_camera.height));
        let attributes = Window::default_attributes()
            .with_title(format!("vksplat view — {}", o.title))
            .with_inner_size(PhysicalSize::new(w, h));
        let window = event_loop.create_window(attributes).map_err(|e| Error::Window(format!("create window: {e}")))?;
        let device = WindowDevice::new(&window, &o.context)?;
        // The embedding step: vksplat runs on the viewer's device and queue.
        let ctx = Context::from_external_tuned(device.external(), o.context.fence_timeout, &o.context.tune)?;
        let scene = GpuScene::upload_as(&ctx, &o.scene, o.kind)?;
        let gpu = FrameGpu::new(ctx, scene, o.render)?;
        let size = window.inner_size();
        let swapchain = Swapchain::new(&device, size.width.max(1), size.height.max(1), o.vsync, None)?;
        let sync = FrameSync::new(&device.device, device.family, swapchain.images.len())?;
        // Orbit about the scene's centre, as the framed orbit view looks at it.
        let (centre, _) = o.scene.framing();
        let centre = glam::DVec3::from(centre).as_vec3();
        let distance = (o.orbit.position() - centre).length().max(1e-3);
        let rig = match o.start_view {
            Some(v) => CameraRig::from_view(&o.cameras[v].camera, distance),
            None => CameraRig::from_view(&o.orbit, distance),
        };
        self.report.device = device.info.name.clone();
        self.running = Some(Running {
            gpu,
            sync,
            swapchain: Some(swapchain),
            device,
            window,
            first_rig: rig.clone(),
            rig,
            view_index: o.start_view,
            input: Input::default(),
            recreate: false,
        });
        Ok(())
    }

    fn redraw(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        let Some(r) = self.running.as_mut() else { return Ok(()) };
        let size = r.window.inner_size();
        if size.width == 0 || size.height == 0 {
            return Ok(()); // minimised
        }
        let now = Instant::now();
        let dt = self.stats.last_start.map_or(0.0, |t| (now - t).as_secs_f32()).min(0.25);
        apply_held_keys(&mut r.rig, &r.input.held, dt);
        let swapchain_extent = r.swapchain.as_ref().map(|s| s.extent);
        if r.recreate || swapchain_extent.is_none_or(|e| (e.width, e.height) != (size.width, size.height)) {
            // SAFETY: waiting for our own device before replacing what it may still use.
            unsafe { r.device.device.device_wait_idle() }.map_err(|e| Error::vk("vkDeviceWaitIdle", e))?;
            let old = r.swapchain.take();
            let new = Swapchain::new(&r.device, size.width, size.height, self.options.vsync, old)?;
            r.sync.resize_rendered(new.images.len())?;
            r.swapchain = Some(new);
            r.recreate = false;
        }
        let swapchain = r.swapchain.as_ref().expect("created above");
        let timeout = self.options.context.fence_timeout.as_nanos().min(u64::MAX as u128) as u64;
        let Some((index, suboptimal)) = swapchain.acquire(r.sync.acquired, timeout)? else {
            r.recreate = true;
            return Ok(());
        };
        let camera = r.rig.camera(swapchain.extent.width, swapchain.extent.height);
        let last = self.options.frames.is_some_and(|n| self.stats.frames + 1 >= n);
        let want_shot = last && self.options.screenshot.is_some();
        let (drawn, presented) =
            frame::draw(&r.device.device, &r.sync, swapchain, &mut r.gpu, &camera, index, want_shot)?;
        r.recreate |= suboptimal || !presented;
        let messages = r.device.take_validation_messages();
        if !messages.is_empty() {
            return Err(Error::Validation(messages));
        }
        self.report.size = (swapchain.extent.width, swapchain.extent.height);
        if drawn.status.overflowed {
            // Intersections were dropped: the capacity has grown; this frame does not count.
            return Ok(());
        }
        self.stats.frames += 1;
        if let Some(t) = self.stats.last_start {
            let ms = (now - t).as_secs_f64() * 1e3;
            self.stats.recent_frame_ms.push(ms);
            self.stats.all_frame_ms.push(ms);
        }
        self.stats.last_start = Some(now);
        if let Some(g) = drawn.gpu_ms {
            self.stats.recent_gpu_ms.push(g);
            self.stats.all_gpu_ms.push(g);
        }
        if self.stats.last_title.is_none_or(|t| now - t > Duration::from_millis(500)) {
            r.window.set_title(&title(&self.options, r, &self.stats));
            self.stats.recent_frame_ms.clear();
            self.stats.recent_gpu_ms.clear();
            self.stats.last_title = Some(now);
        }
        if let (Some(path), Some(rgb)) = (&self.options.screenshot, drawn.screenshot) {
            let (w, h) = self.report.size;
            let floats: Vec<f32> = rgb.iter().map(|&b| f32::from(b) / 255.0).collect();
            crate::io::save_png_rgb(path, w, h, &floats)?;
        }
        if last {
            event_loop.exit();
        }
        Ok(())
    }

    fn on_window_event(&mut self, event_loop: &ActiveEventLoop, event: WindowEvent) -> Result<()> {
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::RedrawRequested => self.redraw(event_loop)?,
            WindowEvent::Focused(false) => {
                // Key releases are not delivered to an unfocused window: nothing stays held.
                if let Some(r) = self.running.as_mut() {
                    r.input.held.clear();
                    r.input.rotating = false;
                    r.input.panning = false;
                }
            }
            WindowEvent::Resized(_) => {
                if let Some(r) = self.running.as_mut() {
                    r.recreate = true;
                }
            }
            WindowEvent::KeyboardInput { event, .. } => {
                let PhysicalKey::Code(code) = event.physical_key else { return Ok(()) };
                let Some(r) = self.running.as_mut() else { return Ok(()) };
                if event.state == ElementState::Released {
                    r.input.held.remove(&code);
                    return Ok(());
                }
                r.input.held.insert(code);
                if event.repeat {
                    return Ok(());
                }
                let views = self.options.cameras.len();
                let jump = |r: &mut Running, k: usize| {
                    let distance = r.rig.distance;
                    r.rig = CameraRig::from_view(&self.options.cameras[k].camera, distance);
                    r.view_index = Some(k);
                };
                match code {
                    KeyCode::Escape => event_loop.exit(),
                    KeyCode::Tab => r.rig.toggle_mode(),
                    KeyCode::KeyR => {
                        r.rig = r.first_rig.clone();
                        r.view_index = self.options.start_view;
                    }
                    KeyCode::KeyN | KeyCode::ArrowRight if views > 0 => {
                        jump(r, r.view_index.map_or(0, |k| (k + 1) % views));
                    }
                    KeyCode::KeyP | KeyCode::ArrowLeft if views > 0 => {
                        jump(r, r.view_index.map_or(views - 1, |k| (k + views - 1) % views));
                    }
                    _ => {
                        if let Some(k) = digit(code).filter(|&k| k < views) {
                            jump(r, k);
                        }
                    }
                }
            }
            WindowEvent::MouseInput { state, button, .. } => {
                if let Some(r) = self.running.as_mut() {
                    let down = state == ElementState::Pressed;
                    match button {
                        MouseButton::Left => r.input.rotating = down,
                        MouseButton::Right | MouseButton::Middle => r.input.panning = down,
                        _ => {}
                    }
                }
            }
            WindowEvent::CursorMoved { position, .. } => {
                if let Some(r) = self.running.as_mut() {
                    if let Some((x0, y0)) = r.input.cursor {
                        let (dx, dy) = ((position.x - x0) as f32, (position.y - y0) as f32);
                        if r.input.rotating {
                            r.rig.rotate(dx, dy);
                        } else if r.input.panning {
                            r.rig.pan(dx, dy, r.window.inner_size().height);
                        }
                    }
                    r.input.cursor = Some((position.x, position.y));
                }
            }
            WindowEvent::MouseWheel { delta, .. } => {
                if let Some(r) = self.running.as_mut() {
                    let steps = match delta {
                        MouseScrollDelta::LineDelta(_, y) => y,
                        MouseScrollDelta::PixelDelta(p) => (p.y / 40.0) as f32,
                    };
                    r.rig.scroll(steps);
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn fail(&mut self, event_loop: &ActiveEventLoop, e: Error) {
        if self.error.is_none() {
            self.error = Some(e);
        }
        event_loop.exit();
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.running.is_none() && self.error.is_none() {
            if let Err(e) = self.start(event_loop) {
                self.fail(event_loop, e);
            }
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        if let Err(e) = self.on_window_event(event_loop, event) {
            self.fail(event_loop, e);
        }
    }

    fn about_to_wait(&mut self, _event_loop: &ActiveEventLoop) {
        if let Some(r) = &self.running {
            r.window.request_redraw();
        }
    }
}

fn digit(code: KeyCode) -> Option<usize> {
    let digits = [
        KeyCode::Digit1,
        KeyCode::Digit2,
        KeyCode::Digit3,
        KeyCode::Digit4,
        KeyCode::Digit5,
        KeyCode::Digit6,
        KeyCode::Digit7,
        KeyCode::Digit8,
        KeyCode::Digit9,
    ];
    digits.iter().position(|&d| d == code)
}

/// W/S forward/back, A/D left/right, E/Q up/down, held for `dt` seconds.
fn apply_held_keys(rig: &mut CameraRig, held: &HashSet<KeyCode>, dt: f32) {
    let axis = |plus: KeyCode, minus: KeyCode| {
        f32::from(u8::from(held.contains(&plus))) - f32::from(u8::from(held.contains(&minus)))
    };
    let along = axis(KeyCode::KeyW, KeyCode::KeyS);
    let side = axis(KeyCode::KeyD, KeyCode::KeyA);
    let lift = axis(KeyCode::KeyE, KeyCode::KeyQ);
    rig.fly(along, side, lift, dt);
}

fn title(o: &ViewOptions, r: &Running, stats: &Stats) -> String {
    let what = if o.kind == SplatKind::Surfel2d { "surfels" } else { "Gaussians" };
    let mode = match (r.rig.fixed.is_some(), r.view_index, r.rig.mode) {
        (true, Some(k), _) => format!("view {k} ({})", o.cameras[k].name),
        (_, _, Mode::Orbit) => "orbit".into(),
        (_, _, Mode::Fly) => "fly".into(),
    };
    let ms = median(&stats.recent_frame_ms);
    let timing = match (ms, median(&stats.recent_gpu_ms)) {
        (Some(ms), Some(g)) => format!("{ms:.1} ms/frame ({:.0} fps), GPU {g:.1} ms", 1e3 / ms),
        (Some(ms), None) => format!("{ms:.1} ms/frame ({:.0} fps)", 1e3 / ms),
        _ => "…".into(),
    };
    format!("vksplat view — {} — {} {what} — {mode} — {timing}", o.title, o.scene.len())
}
