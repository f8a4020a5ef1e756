//! The page's entry points (wasm32 only): a [`Viewer`] bound to a canvas, drawing with
//! WebGPU where the browser has it and WebGL2 otherwise
//! (`wgpu::util::new_instance_with_webgpu_detection`; the viewer uses render passes only,
//! so the WebGL2 tier shows everything, just more slowly). Errors reach JavaScript as
//! exceptions carrying the validator's message.

use crate::lobe;
use crate::upload::{self, Upload};
use crate::viewer::{Renderer, ToneMap, View};
use lamina_core::material::{Material, ModelKind};
use wasm_bindgen::prelude::*;
use web_sys::HtmlCanvasElement;

/// The viewer of one canvas.
#[wasm_bindgen]
pub struct Viewer {
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    renderer: Renderer,
    backend: String,
    adapter: String,
    /// Loaded materials by model (the demo fills both); `active` is drawn.
    basic: Option<Material>,
    layered: Option<Material>,
    active: ModelKind,
    /// The last capture bundle loaded (compare mode).
    bundle: Option<lamina_core::bundle::Bundle>,
    /// The last comparison (compare mode), its images fetched by `compareImage`.
    comparison: Option<crate::compare::Comparison>,
}

fn err(msg: impl std::fmt::Display) -> JsError {
    JsError::new(&msg.to_string())
}

/// Reads and checks an upload without a viewer: its summary, or throws the validator's
/// messages.
#[wasm_bindgen(js_name = checkUpload)]
pub fn check_upload(name: &str, bytes: &[u8]) -> Result<String, JsError> {
    let u = upload::parse(name, bytes).map_err(err)?;
    Ok(upload::summary(name, &u))
}

/// Creates the viewer on `canvas` (its current size in device pixels).
#[wasm_bindgen(js_name = createViewer)]
pub async fn create_viewer(canvas: HtmlCanvasElement) -> Result<Viewer, JsError> {
    let (width, height) = (canvas.width().max(1), canvas.height().max(1));
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::BROWSER_WEBGPU | wgpu::Backends::GL;
    let instance = wgpu::util::new_instance_with_webgpu_detection(desc).await;
    let surface = instance
        .create_surface(wgpu::SurfaceTarget::Canvas(canvas))
        .map_err(|e| err(format!("cannot draw on the canvas: {e}")))?;
    let adapter = instance
        .request_adapter(&wgpu::RequestAdapterOptions {
            compatible_surface: Some(&surface),
            ..Default::default()
        })
        .await
        .map_err(|e| err(format!("no WebGPU or WebGL2 adapter: {e}")))?;
    let info = adapter.get_info();
    let backend = match info.backend {
        wgpu::Backend::BrowserWebGpu => "WebGPU",
        wgpu::Backend::Gl => "WebGL2",
        _ => "other",
    }
    .to_string();
    let (device, queue) = adapter
        .request_device(&wgpu::DeviceDescriptor {
            label: Some("lamina viewer"),
            required_limits: adapter.limits(),
            ..Default::default()
        })
        .await
        .map_err(|e| err(format!("cannot open the GPU device: {e}")))?;
    let caps = surface.get_capabilities(&adapter);
    let format = caps
        .formats
        .iter()
        .copied()
        .find(|f| {
            matches!(
                f,
                wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Rgba8Unorm
            )
        })
        .or_else(|| caps.formats.first().copied())
        .ok_or_else(|| err("the canvas offers no texture format"))?;
    let config = wgpu::SurfaceConfiguration {
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
        format,
        width,
        height,
        present_mode: wgpu::PresentMode::Fifo,
        desired_maximum_frame_latency: 2,
        alpha_mode: caps
            .alpha_modes
            .first()
            .copied()
            .unwrap_or(wgpu::CompositeAlphaMode::Auto),
        view_formats: vec![],
        color_space: wgpu::SurfaceColorSpace::Auto,
    };
    surface.configure(&device, &config);
    let renderer = Renderer::new(device, queue, width, height);
    Ok(Viewer {
        surface,
        config,
        renderer,
        backend,
        adapter: format!("{} ({:?})", info.name, info.backend),
        basic: None,
        layered: None,
        active: ModelKind::Layered,
        bundle: None,
        comparison: None,
    })
}

fn model_name(m: ModelKind) -> &'static str {
    match m {
        ModelKind::Basic => "basic",
        ModelKind::Layered => "layered",
    }
}

#[wasm_bindgen]
impl Viewer {
    /// "WebGPU" or "WebGL2".
    pub fn backend(&self) -> String {
        self.backend.clone()
    }

    /// The adapter's name and backend, for reports.
    pub fn adapter(&self) -> String {
        self.adapter.clone()
    }

    /// Loads the built-in demo: the example leaf in both models (layered shown).
    #[wasm_bindgen(js_name = loadDemo)]
    pub fn load_demo(&mut self, resolution: usize) -> Result<(), JsError> {
        let seed = 1;
        let layered =
            lamina_core::examples::make("example:leaf", ModelKind::Layered, resolution, seed)
                .map_err(err)?;
        let basic = lamina_core::examples::make("example:leaf", ModelKind::Basic, resolution, seed)
            .map_err(err)?;
        self.basic = Some(basic);
        self.layered = Some(layered);
        self.show(ModelKind::Layered)
    }

    /// Loads a dropped or picked file: a fitted material (`.laminamat`) is shown at once;
    /// a capture bundle (`.lamina`) is kept for compare mode. Returns a one-line summary;
    /// a bad upload throws the validator's messages (one per line), naming the file.
    #[wasm_bindgen(js_name = loadFile)]
    pub fn load_file(&mut self, name: &str, bytes: &[u8]) -> Result<String, JsError> {
        let u = upload::parse(name, bytes).map_err(err)?;
        let line = upload::summary(name, &u);
        match u {
            Upload::Material(m) => {
                let model = m.model;
                match model {
                    ModelKind::Basic => self.basic = Some(*m),
                    ModelKind::Layered => self.layered = Some(*m),
                }
                self.show(model)?;
            }
            Upload::Bundle(b) => {
                self.bundle = Some(*b);
                self.comparison = None;
            }
        }
        Ok(line)
    }

    /// Shows a loaded material of the given model ("basic" or "layered").
    #[wasm_bindgen(js_name = showModel)]
    pub fn show_model(&mut self, model: &str) -> Result<(), JsError> {
        let m = match model {
            "basic" => ModelKind::Basic,
            "layered" => ModelKind::Layered,
            _ => return Err(err(format!("unknown model {model:?} (basic or layered)"))),
        };
        self.show(m)
    }

    fn show(&mut self, model: ModelKind) -> Result<(), JsError> {
        let m = match model {
            ModelKind::Basic => self.basic.as_ref(),
            ModelKind::Layered => self.layered.as_ref(),
        }
        .ok_or_else(|| err(format!("no {} material is loaded", model_name(model))))?;
        self.renderer.set_material(m).map_err(err)?;
        self.active = model;
        Ok(())
    }

    /// The model shown, and those loaded: `{"active": ..., "loaded": [...]}`.
    pub fn models(&self) -> String {
        let mut loaded = Vec::new();
        if self.basic.is_some() {
            loaded.push("basic");
        }
        if self.layered.is_some() {
            loaded.push("layered");
        }
        serde_json::json!({"active": model_name(self.active), "loaded": loaded}).to_string()
    }

    /// Texture names of the active model (the channel views 0..).
    #[wasm_bindgen(js_name = textureNames)]
    pub fn texture_names(&self) -> Vec<String> {
        self.active
            .texture_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// Resizes the canvas's drawing buffer (device pixels).
    pub fn resize(&mut self, width: u32, height: u32) {
        let (width, height) = (width.max(1), height.max(1));
        if (width, height) == (self.config.width, self.config.height) {
            return;
        }
        self.config.width = width;
        self.config.height = height;
        self.surface.configure(self.renderer.device(), &self.config);
        self.renderer.resize(width, height);
    }

    /// Draws one frame; returns the number of samples in the displayed image.
    pub fn frame(&mut self) -> Result<u32, JsError> {
        let tex = match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                self.surface.configure(self.renderer.device(), &self.config);
                return Ok(self.renderer.samples());
            }
            _ => return Ok(self.renderer.samples()),
        };
        let view = tex.texture.create_view(&Default::default());
        self.renderer.render(&view, self.config.format);
        self.renderer.queue().present(tex);
        Ok(self.renderer.samples())
    }

    /// Whether the next frame would change the picture.
    #[wasm_bindgen(js_name = needsFrame)]
    pub fn needs_frame(&self) -> bool {
        self.renderer.needs_frame()
    }

    pub fn samples(&self) -> u32 {
        self.renderer.samples()
    }

    /// Orbits the camera by degrees.
    pub fn orbit(&mut self, d_azimuth: f32, d_elevation: f32) {
        let s = &mut self.renderer.state;
        s.camera_azimuth_deg = (s.camera_azimuth_deg + d_azimuth).rem_euclid(360.0);
        s.camera_elevation_deg = (s.camera_elevation_deg + d_elevation).clamp(-85.0, 85.0);
    }

    /// Multiplies the camera distance.
    pub fn zoom(&mut self, factor: f32) {
        let s = &mut self.renderer.state;
        s.camera_distance_mm = (s.camera_distance_mm * factor).clamp(20.0, 5000.0);
    }

    /// Moves the light by degrees, independently of the camera.
    #[wasm_bindgen(js_name = moveLight)]
    pub fn move_light(&mut self, d_azimuth: f32, d_elevation: f32) {
        let s = &mut self.renderer.state;
        s.light_azimuth_deg = (s.light_azimuth_deg + d_azimuth).rem_euclid(360.0);
        s.light_elevation_deg = (s.light_elevation_deg + d_elevation).clamp(-85.0, 85.0);
    }

    /// Puts the light on the front (`true`) or the back side, mirrored through the leaf.
    #[wasm_bindgen(js_name = setLightSide)]
    pub fn set_light_side(&mut self, front: bool) {
        let s = &mut self.renderer.state;
        let az = s.light_azimuth_deg.rem_euclid(360.0);
        let on_front = !(90.0..270.0).contains(&az);
        if on_front != front {
            s.light_azimuth_deg = (180.0 - az).rem_euclid(360.0);
        }
    }

    #[wasm_bindgen(js_name = setExposure)]
    pub fn set_exposure(&mut self, stops: f32) {
        self.renderer.state.exposure_stops = stops;
    }

    #[wasm_bindgen(js_name = setLightPower)]
    pub fn set_light_power(&mut self, power: f32) {
        self.renderer.state.light_power = power.max(0.0);
    }

    /// "clamp", "reinhard" or "aces".
    #[wasm_bindgen(js_name = setToneMap)]
    pub fn set_tone_map(&mut self, name: &str) -> Result<(), JsError> {
        self.renderer.state.tone_map = match name {
            "clamp" => ToneMap::Clamp,
            "reinhard" => ToneMap::Reinhard,
            "aces" => ToneMap::Aces,
            _ => return Err(err(format!("unknown tone map {name:?}"))),
        };
        Ok(())
    }

    /// "radiance", "texture:<k>", "normals", "mask" or "height".
    #[wasm_bindgen(js_name = setView)]
    pub fn set_view(&mut self, name: &str) -> Result<(), JsError> {
        self.renderer.state.view = match name {
            "radiance" => View::Radiance,
            "normals" => View::Normals,
            "mask" => View::Mask,
            "height" => View::Height,
            _ => match name.strip_prefix("texture:").and_then(|k| k.parse().ok()) {
                Some(k) if (k as usize) < self.active.texture_names().len() => View::Texture(k),
                _ => return Err(err(format!("unknown view {name:?}"))),
            },
        };
        Ok(())
    }

    #[wasm_bindgen(js_name = setMaxBounces)]
    pub fn set_max_bounces(&mut self, n: u32) {
        self.renderer.state.max_bounces = n.clamp(1, 1024);
    }

    /// The view state as JSON (angles in degrees, lengths in mm).
    pub fn state(&self) -> String {
        let s = &self.renderer.state;
        serde_json::json!({
            "camera": {"azimuth_deg": s.camera_azimuth_deg, "elevation_deg": s.camera_elevation_deg,
                       "distance_mm": s.camera_distance_mm},
            "light": {"azimuth_deg": s.light_azimuth_deg, "elevation_deg": s.light_elevation_deg,
                      "distance_mm": s.light_distance_mm, "power": s.light_power},
            "exposure_stops": s.exposure_stops,
            "max_bounces": s.max_bounces,
            "samples": self.renderer.samples(),
            "backend": self.backend,
        })
        .to_string()
    }

    /// The texel under canvas pixel `(x, y)`, as `[i, j]`, or `undefined`.
    pub fn pick(&self, x: f32, y: f32) -> Option<Vec<u32>> {
        let m = match self.active {
            ModelKind::Basic => self.basic.as_ref(),
            ModelKind::Layered => self.layered.as_ref(),
        }?;
        self.renderer
            .pick(m, x, y)
            .map(|(i, j)| vec![i as u32, j as u32])
    }

    /// Lobe plots at texel `(i, j)` for every loaded model (paper Fig. 11), as JSON:
    /// `{"<model>": [{"cos_i": c, "theta_deg": [...], "value": [[r,g,b], ...]}, ...]}`.
    pub fn lobes(&self, i: usize, j: usize, samples: u64) -> Result<String, JsError> {
        let mut out = serde_json::Map::new();
        for m in [self.basic.as_ref(), self.layered.as_ref()]
            .into_iter()
            .flatten()
        {
            if i >= m.width || j >= m.height {
                return Err(err(format!(
                    "texel ({i}, {j}) is outside the {}×{} material",
                    m.width, m.height
                )));
            }
            let curves = lobe::lobes(m, i, j, samples).map_err(err)?;
            out.insert(
                model_name(m.model).to_string(),
                serde_json::to_value(curves).map_err(err)?,
            );
        }
        Ok(serde_json::Value::Object(out).to_string())
    }

    /// The displayed image as RGBA8 (a Promise of a `Uint8Array` of width × height × 4).
    pub fn screenshot(&mut self) -> js_sys::Promise {
        let fut = self.renderer.read_rgba();
        wasm_bindgen_futures::future_to_promise(async move {
            let v = fut.await.map_err(|e| JsValue::from(err(e)))?;
            Ok(js_sys::Uint8Array::from(&v[..]).into())
        })
    }

    /// The captures of the loaded bundle, as JSON
    /// `[{"index": k, "camera": id, "light": id, "camera_side": .., "light_side": .., "holdout": b}]`
    /// (`[]` without a bundle).
    pub fn captures(&self) -> String {
        let Some(b) = &self.bundle else {
            return "[]".into();
        };
        let list: Vec<_> = b
            .manifest
            .captures
            .iter()
            .enumerate()
            .map(|(k, c)| {
                serde_json::json!({
                    "index": k, "camera": c.camera, "light": c.light, "holdout": c.holdout,
                    "camera_side": b.manifest.camera(&c.camera).map(|x| x.side),
                    "light_side": b.manifest.light(&c.light).map(|x| x.side),
                })
            })
            .collect();
        serde_json::Value::Array(list).to_string()
    }

    /// Compares capture `index` of the loaded bundle with the shown material rendered by
    /// `lamina-core` at `spp` samples per pixel (at most `max_pixels` pixels: larger
    /// cameras are rendered at a reduced resolution). Returns JSON `{"rmse", "width",
    /// "height", "scale", "pixels", "model", "camera", "light", "error_range"}`; the images
    /// come from `compareImage`.
    pub fn compare(
        &mut self,
        index: usize,
        spp: u32,
        max_pixels: usize,
    ) -> Result<String, JsError> {
        let b = self
            .bundle
            .as_ref()
            .ok_or_else(|| err("open a .lamina bundle to compare"))?;
        let m = match self.active {
            ModelKind::Basic => self.basic.as_ref(),
            ModelKind::Layered => self.layered.as_ref(),
        }
        .ok_or_else(|| err("no material is loaded"))?;
        let c = crate::compare::compare(b, index, m, spp, max_pixels).map_err(err)?;
        let cap = b.manifest.captures.get(index);
        let out = serde_json::json!({
            "rmse": c.rmse, "width": c.width, "height": c.height, "scale": c.scale,
            "pixels": c.pixels, "model": model_name(m.model), "camera": cap.map(|x| &x.camera),
            "light": cap.map(|x| &x.light), "error_range": c.error_range, "spp": spp.max(1),
        });
        self.comparison = Some(c);
        Ok(out.to_string())
    }

    /// An image of the last comparison as RGBA8 (`width × height × 4`): "photo" or
    /// "render" (tone-mapped with the viewer's exposure and curve), or "error".
    #[wasm_bindgen(js_name = compareImage)]
    pub fn compare_image(&self, which: &str) -> Result<Vec<u8>, JsError> {
        use crate::compare::{tone_map, Curve};
        let c = self
            .comparison
            .as_ref()
            .ok_or_else(|| err("no comparison yet"))?;
        let s = &self.renderer.state;
        let curve = match s.tone_map {
            ToneMap::Clamp => Curve::Clamp,
            ToneMap::Reinhard => Curve::Reinhard,
            ToneMap::Aces => Curve::Aces,
        };
        match which {
            "photo" => Ok(tone_map(&c.photo, s.exposure_stops, curve)),
            "render" => Ok(tone_map(&c.render, s.exposure_stops, curve)),
            "error" => Ok(c.error_rgba.clone()),
            _ => Err(err(format!(
                "unknown compare image {which:?} (photo, render or error)"
            ))),
        }
    }

    /// The last comparison's linear data, before tone mapping: "photo" or "render" as RGB
    /// floats (`width × height × 3`, row-major), or "mask" (1 where the RMSE counts the
    /// pixel, else 0, `width × height`) — what the end-to-end test checks against
    /// `lamina render`.
    #[wasm_bindgen(js_name = compareLinear)]
    pub fn compare_linear(&self, which: &str) -> Result<Vec<f32>, JsError> {
        let c = self
            .comparison
            .as_ref()
            .ok_or_else(|| err("no comparison yet"))?;
        let rgb = |img: &lamina_core::image::RgbImage| img.data.iter().flatten().copied().collect();
        match which {
            "photo" => Ok(rgb(&c.photo)),
            "render" => Ok(rgb(&c.render)),
            "mask" => Ok(c
                .mask
                .data
                .iter()
                .map(|&v| if v != 0 { 1.0 } else { 0.0 })
                .collect()),
            _ => Err(err(format!(
                "unknown compare data {which:?} (photo, render or mask)"
            ))),
        }
    }

    pub fn width(&self) -> u32 {
        self.config.width
    }

    pub fn height(&self) -> u32 {
        self.config.height
    }
}
