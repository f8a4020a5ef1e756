//! The viewer's renderer: the material's displaced height map as a mesh, lit by a point
//! light placed independently of the orbit camera, with the basic model evaluated exactly
//! in the fragment shader and the layered model by progressive Monte Carlo (one
//! pre-integrated path sample per channel, pixel and frame, accumulated in a float target
//! while nothing moves, restarted when the camera, light or view changes).
//!
//! Platform-independent: it draws into any texture view, so the page renders into its
//! canvas and the native tests render the same view off-screen on llvmpipe.

use crate::shaders;
use crate::tables;
use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec3};
use lamina_core::material::{Material, ModelKind};
use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};

/// The accumulation target's format: renderable everywhere (WebGL2 with
/// `EXT_color_buffer_float`), read with `textureLoad`, so no blending or filtering needed.
const ACCUM_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba32Float;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Texture-array layer of (mask, height).
const AUX_LAYER: u32 = 4;
/// The layered view stops refining after this many frames.
pub const MAX_SAMPLES: u32 = 4096;
/// Largest mesh side in vertices (the height map is subsampled to fit).
const MESH_MAX: usize = 256;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FrameUniform {
    view_proj: [[f32; 4]; 4],
    camera: [f32; 4],
    light: [f32; 4],
    light_axis: [f32; 4],
    intensity: [f32; 4],
    plane: [f32; 4],
    layered_g_rough: [f32; 4],
    misc: [f32; 4],
    mode: [u32; 4],
    display: [u32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Vertex {
    pos: [f32; 3],
    normal: [f32; 3],
    uv: [f32; 2],
}

/// What the mesh shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    /// Relit radiance (the material's model).
    Radiance,
    /// The model's parameter texture `k` (`ModelKind::texture_names` order), raw.
    Texture(u32),
    Normals,
    Mask,
    Height,
}

impl View {
    fn code(self) -> u32 {
        match self {
            View::Radiance => 0,
            View::Texture(k) => 1 + k.min(3),
            View::Normals => 5,
            View::Mask => 6,
            View::Height => 7,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ToneMap {
    Clamp,
    Reinhard,
    Aces,
}

/// Everything a user can change. Angles in degrees, lengths in mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewState {
    /// Orbit camera about the centre of the object plane: azimuth about +y (0 = looking at
    /// the front, 180 = the back), elevation toward +y.
    pub camera_azimuth_deg: f32,
    pub camera_elevation_deg: f32,
    pub camera_distance_mm: f32,
    pub fov_deg: f32,
    /// The point light, in the same spherical coordinates, its axis aimed at the centre.
    pub light_azimuth_deg: f32,
    pub light_elevation_deg: f32,
    pub light_distance_mm: f32,
    /// Irradiance the light gives at the centre at normal incidence (its intensity is
    /// this times the distance squared).
    pub light_power: f32,
    pub exposure_stops: f32,
    pub tone_map: ToneMap,
    pub view: View,
    pub max_bounces: u32,
}

impl ViewState {
    /// The state restarting accumulation depends on (not exposure or tone map).
    fn accumulation_key(&self) -> [f32; 9] {
        [
            self.camera_azimuth_deg,
            self.camera_elevation_deg,
            self.camera_distance_mm,
            self.fov_deg,
            self.light_azimuth_deg,
            self.light_elevation_deg,
            self.light_distance_mm,
            self.light_power,
            self.view.code() as f32 + 1000.0 * self.max_bounces as f32,
        ]
    }
}

/// Unit direction of spherical coordinates (azimuth about +y from +z, elevation to +y).
pub fn orbit_dir(azimuth_deg: f32, elevation_deg: f32) -> Vec3 {
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    Vec3::new(a.sin() * e.cos(), e.sin(), a.cos() * e.cos())
}

/// A material uploaded to the GPU.
struct Scene {
    model: ModelKind,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    bind: wgpu::BindGroup,
    plane: [f32; 4],
    height_range: [f32; 2],
    layered: [f32; 5],
}

/// The renderer for one output size.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    width: u32,
    height: u32,
    frame: wgpu::Buffer,
    bgl0: wgpu::BindGroupLayout,
    bgl_acc: wgpu::BindGroupLayout,
    bgl_disp: wgpu::BindGroupLayout,
    accumulate: wgpu::RenderPipeline,
    display_layout: wgpu::PipelineLayout,
    display_module: wgpu::ShaderModule,
    /// Display pipelines by output format.
    display: Vec<(wgpu::TextureFormat, wgpu::RenderPipeline)>,
    targets: Targets,
    scene: Option<Scene>,
    empty_bind: wgpu::BindGroup,
    cur: usize,
    frame_index: u32,
    samples: u32,
    last_key: Option<[f32; 9]>,
    pub state: ViewState,
}

/// The size-dependent targets.
struct Targets {
    _accum: [wgpu::Texture; 2],
    depth: wgpu::TextureView,
    accum_views: [wgpu::TextureView; 2],
    /// Group 1 for accumulating into `1 - i` (reads `i`) and for displaying `i`.
    acc_bind: [wgpu::BindGroup; 2],
    disp_bind: [wgpu::BindGroup; 2],
}

fn tex_entry(binding: u32, dim: wgpu::TextureViewDimension) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float { filterable: false },
            view_dimension: dim,
            multisampled: false,
        },
        count: None,
    }
}

fn uniform_entry(binding: u32) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

impl Renderer {
    pub fn new(device: wgpu::Device, queue: wgpu::Queue, width: u32, height: u32) -> Self {
        let source = shaders::with_models(shaders::VIEWER);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("viewer"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let frame = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame"),
            size: std::mem::size_of::<FrameUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bgl0 = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("scene"),
            entries: &[
                uniform_entry(0),
                uniform_entry(1),
                tex_entry(2, wgpu::TextureViewDimension::D2Array),
            ],
        });
        let bgl_acc = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("previous"),
            entries: &[tex_entry(0, wgpu::TextureViewDimension::D2)],
        });
        let bgl_disp = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("accum"),
            entries: &[tex_entry(1, wgpu::TextureViewDimension::D2)],
        });
        let acc_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("accumulate"),
            bind_group_layouts: &[Some(&bgl0), Some(&bgl_acc)],
            immediate_size: 0,
        });
        let display_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("display"),
            bind_group_layouts: &[Some(&bgl0), Some(&bgl_disp)],
            immediate_size: 0,
        });
        let accumulate = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("accumulate"),
            layout: Some(&acc_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_mesh"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: std::mem::size_of::<Vertex>() as u64,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x2],
                })],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: Some(wgpu::DepthStencilState {
                format: DEPTH_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_accumulate"),
                compilation_options: Default::default(),
                targets: &[Some(ACCUM_FORMAT.into())],
            }),
            multiview_mask: None,
            cache: None,
        });
        let targets = Targets::new(&device, &bgl_acc, &bgl_disp, width, height);
        let empty_bind = empty_scene_bind(&device, &queue, &bgl0, &frame);
        Self {
            device,
            queue,
            width,
            height,
            frame,
            bgl0,
            bgl_acc,
            bgl_disp,
            accumulate,
            display_layout,
            display_module: module,
            display: Vec::new(),
            targets,
            scene: None,
            empty_bind,
            cur: 0,
            frame_index: 0,
            samples: 0,
            last_key: None,
            state: ViewState {
                camera_azimuth_deg: 0.0,
                camera_elevation_deg: 0.0,
                camera_distance_mm: 300.0,
                fov_deg: 35.0,
                light_azimuth_deg: 25.0,
                light_elevation_deg: 30.0,
                light_distance_mm: 200.0,
                light_power: 1.0,
                exposure_stops: 1.0,
                tone_map: ToneMap::Aces,
                view: View::Radiance,
                max_bounces: 32,
            },
        }
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Frames accumulated into the current image.
    pub fn samples(&self) -> u32 {
        self.samples
    }

    pub fn model(&self) -> Option<ModelKind> {
        self.scene.as_ref().map(|s| s.model)
    }

    pub fn resize(&mut self, width: u32, height: u32) {
        let (width, height) = (width.max(1), height.max(1));
        if (width, height) == (self.width, self.height) {
            return;
        }
        self.targets = Targets::new(&self.device, &self.bgl_acc, &self.bgl_disp, width, height);
        self.width = width;
        self.height = height;
        self.last_key = None;
    }

    /// Uploads a material (mesh, textures, globals) and frames it with the camera.
    pub fn set_material(&mut self, m: &Material) -> Result<(), String> {
        let scene = Scene::new(&self.device, &self.queue, &self.bgl0, &self.frame, m)?;
        let (w, h) = (
            scene.plane[2] - scene.plane[0],
            scene.plane[3] - scene.plane[1],
        );
        let half = 0.5 * (w * w + h * h).sqrt();
        self.state.camera_distance_mm = 1.15 * half / (0.5 * self.state.fov_deg.to_radians()).tan();
        self.state.light_distance_mm = 2.0 * half.max(1.0);
        self.scene = Some(scene);
        self.last_key = None;
        Ok(())
    }

    /// Centre of the object plane (the orbit target).
    fn target(&self) -> Vec3 {
        match &self.scene {
            Some(s) => Vec3::new(
                0.5 * (s.plane[0] + s.plane[2]),
                0.5 * (s.plane[1] + s.plane[3]),
                0.0,
            ),
            None => Vec3::ZERO,
        }
    }

    pub fn camera_position(&self) -> Vec3 {
        self.target()
            + orbit_dir(
                self.state.camera_azimuth_deg,
                self.state.camera_elevation_deg,
            ) * self.state.camera_distance_mm
    }

    pub fn light_position(&self) -> Vec3 {
        self.target()
            + orbit_dir(self.state.light_azimuth_deg, self.state.light_elevation_deg)
                * self.state.light_distance_mm
    }

    pub fn view_proj(&self) -> Mat4 {
        let eye = self.camera_position();
        let d = self.state.camera_distance_mm;
        let view = Mat4::look_at_rh(eye, self.target(), Vec3::Y);
        let aspect = self.width as f32 / self.height as f32;
        let proj =
            Mat4::perspective_rh(self.state.fov_deg.to_radians(), aspect, d * 0.05, d * 10.0);
        proj * view
    }

    fn uniform(&self, restart: bool, encode_srgb: bool) -> FrameUniform {
        let s = &self.state;
        let eye = self.camera_position();
        let light = self.light_position();
        let axis = (self.target() - light).normalize_or_zero();
        let intensity = s.light_power * s.light_distance_mm * s.light_distance_mm;
        let (plane, hr, lay, model, layers) = match &self.scene {
            Some(sc) => (
                sc.plane,
                sc.height_range,
                sc.layered,
                u32::from(sc.model == ModelKind::Layered),
                sc.model.texture_names().len() as u32,
            ),
            None => ([0.0; 4], [0.0; 2], [0.0; 5], 0, 0),
        };
        FrameUniform {
            view_proj: self.view_proj().to_cols_array_2d(),
            camera: [eye.x, eye.y, eye.z, 1.0],
            light: [light.x, light.y, light.z, 1.0],
            light_axis: [axis.x, axis.y, axis.z, 0.0],
            intensity: [intensity, intensity, intensity, 0.0],
            plane,
            layered_g_rough: [lay[0], lay[1], lay[2], lay[3]],
            misc: [lay[4], s.exposure_stops, hr[0], hr[1]],
            mode: [s.view.code(), model, self.frame_index, u32::from(restart)],
            display: [
                match s.tone_map {
                    ToneMap::Clamp => 0,
                    ToneMap::Reinhard => 1,
                    ToneMap::Aces => 2,
                },
                u32::from(encode_srgb),
                s.max_bounces,
                layers,
            ],
        }
    }

    fn display_pipeline(&mut self, format: wgpu::TextureFormat) -> wgpu::RenderPipeline {
        if let Some((_, p)) = self.display.iter().find(|(f, _)| *f == format) {
            return p.clone();
        }
        let p = self
            .device
            .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("display"),
                layout: Some(&self.display_layout),
                vertex: wgpu::VertexState {
                    module: &self.display_module,
                    entry_point: Some("vs_full"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: Default::default(),
                depth_stencil: None,
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &self.display_module,
                    entry_point: Some("fs_display"),
                    compilation_options: Default::default(),
                    targets: &[Some(format.into())],
                }),
                multiview_mask: None,
                cache: None,
            });
        self.display.push((format, p.clone()));
        p
    }

    /// Whether the next [`Self::render`] adds a sample (something changed, or the layered
    /// view is still refining).
    pub fn needs_frame(&self) -> bool {
        let changed = self.last_key != Some(self.state.accumulation_key());
        let refining = self
            .scene
            .as_ref()
            .is_some_and(|s| s.model == ModelKind::Layered)
            && self.state.view == View::Radiance
            && self.samples < MAX_SAMPLES;
        changed || refining
    }

    /// Accumulates a frame if needed and displays the running average into `target`
    /// (of `format`, which decides whether the shader encodes sRGB).
    pub fn render(&mut self, target: &wgpu::TextureView, format: wgpu::TextureFormat) {
        let key = self.state.accumulation_key();
        let restart = self.last_key != Some(key);
        let accumulate = self.scene.is_some() && self.needs_frame();
        let uniform = self.uniform(restart, !format.is_srgb());
        self.queue
            .write_buffer(&self.frame, 0, bytemuck::bytes_of(&uniform));
        let display = self.display_pipeline(format);
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        if accumulate {
            if let Some(scene) = &self.scene {
                let out = 1 - self.cur;
                let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("accumulate"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &self.targets.accum_views[out],
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                        view: &self.targets.depth,
                        depth_ops: Some(wgpu::Operations {
                            load: wgpu::LoadOp::Clear(1.0),
                            store: wgpu::StoreOp::Discard,
                        }),
                        stencil_ops: None,
                    }),
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                });
                pass.set_pipeline(&self.accumulate);
                pass.set_bind_group(0, &scene.bind, &[]);
                pass.set_bind_group(1, &self.targets.acc_bind[self.cur], &[]);
                pass.set_vertex_buffer(0, scene.vertices.slice(..));
                pass.set_index_buffer(scene.indices.slice(..), wgpu::IndexFormat::Uint32);
                pass.draw_indexed(0..scene.index_count, 0, 0..1);
            }
            self.cur = 1 - self.cur;
            self.samples = if restart { 1 } else { self.samples + 1 };
            self.frame_index = self.frame_index.wrapping_add(1);
            self.last_key = Some(key);
        }
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("display"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: None,
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&display);
            let bind0 = self.scene.as_ref().map_or(&self.empty_bind, |s| &s.bind);
            pass.set_bind_group(0, bind0, &[]);
            pass.set_bind_group(1, &self.targets.disp_bind[self.cur], &[]);
            pass.draw(0..3, 0..1);
        }
        self.queue.submit([enc.finish()]);
    }

    /// Displays the current image into an RGBA8 (sRGB-encoded) buffer: `width × height × 4`
    /// bytes, rows top to bottom. Accumulates a frame first if one is due.
    pub fn read_rgba(&mut self) -> impl Future<Output = Result<Vec<u8>, String>> {
        let format = wgpu::TextureFormat::Rgba8Unorm;
        let tex = self.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("screenshot"),
            size: wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        self.render(&tex.create_view(&Default::default()), format);
        let row = self.width * 4;
        let padded = row.div_ceil(256) * 256;
        let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("screenshot readback"),
            size: u64::from(padded * self.height),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &tex,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buf,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
        self.queue.submit([enc.finish()]);
        let (height, device) = (self.height, self.device.clone());
        let slot = Oneshot::default();
        let tx = slot.clone();
        buf.slice(..)
            .map_async(wgpu::MapMode::Read, move |r| tx.send(r));
        // Native: block until the copy is done; on the web the browser drives it.
        #[cfg(not(target_arch = "wasm32"))]
        let _ = device.poll(wgpu::PollType::wait_indefinitely());
        async move {
            // WebGL2: wgpu-core completes mappings when polled; WebGPU: the browser does.
            #[cfg(target_arch = "wasm32")]
            while !slot.is_ready() {
                let _ = device.poll(wgpu::PollType::Poll);
                yield_to_browser().await;
            }
            slot.await
                .map_err(|e| format!("reading the image back failed: {e}"))?;
            let data = buf
                .slice(..)
                .get_mapped_range()
                .map_err(|e| format!("reading the image back failed: {e}"))?;
            let mut out = Vec::with_capacity((row * height) as usize);
            for y in 0..height as usize {
                let start = y * padded as usize;
                out.extend_from_slice(&data[start..start + row as usize]);
            }
            Ok(out)
        }
    }

    /// The texel `(i, j)` under the output pixel `(x, y)` (top-left origin), found by
    /// intersecting the camera ray with the displaced surface (fixed-point iteration on
    /// the height); `None` off the object plane.
    pub fn pick(&self, m: &Material, x: f32, y: f32) -> Option<(usize, usize)> {
        let inv = self.view_proj().inverse();
        let ndc = glam::Vec2::new(
            2.0 * (x + 0.5) / self.width as f32 - 1.0,
            1.0 - 2.0 * (y + 0.5) / self.height as f32,
        );
        let near = inv.project_point3(ndc.extend(0.0));
        let far = inv.project_point3(ndc.extend(1.0));
        let dir = (far - near).normalize_or_zero();
        if dir.z.abs() < 1e-6 {
            return None;
        }
        let p = &m.object_plane;
        let to_texel = |q: Vec3| -> Option<(usize, usize)> {
            let u = (f64::from(q.x) - p.min[0]) / (p.max[0] - p.min[0]);
            let v = (p.max[1] - f64::from(q.y)) / (p.max[1] - p.min[1]);
            if !(0.0..1.0).contains(&u) || !(0.0..1.0).contains(&v) {
                return None;
            }
            Some((
                (u * m.width as f64) as usize,
                (v * m.height as f64) as usize,
            ))
        };
        let mut z = 0.0f32;
        let mut hit = None;
        for _ in 0..6 {
            let t = (z - near.z) / dir.z;
            let q = near + dir * t;
            hit = to_texel(q);
            match hit {
                Some((i, j)) => z = m.height_mm.get(i, j),
                None => break,
            }
        }
        hit
    }
}

impl Targets {
    fn new(
        device: &wgpu::Device,
        bgl_acc: &wgpu::BindGroupLayout,
        bgl_disp: &wgpu::BindGroupLayout,
        width: u32,
        height: u32,
    ) -> Self {
        let size = wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        };
        let make = |format, usage, label| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING;
        let accum = [
            make(ACCUM_FORMAT, usage, "accum 0"),
            make(ACCUM_FORMAT, usage, "accum 1"),
        ];
        let depth = make(
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
            "depth",
        )
        .create_view(&Default::default());
        let accum_views = [
            accum[0].create_view(&Default::default()),
            accum[1].create_view(&Default::default()),
        ];
        let bind = |layout, binding, view: &wgpu::TextureView| {
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout,
                entries: &[wgpu::BindGroupEntry {
                    binding,
                    resource: wgpu::BindingResource::TextureView(view),
                }],
            })
        };
        Self {
            acc_bind: [
                bind(bgl_acc, 0, &accum_views[0]),
                bind(bgl_acc, 0, &accum_views[1]),
            ],
            disp_bind: [
                bind(bgl_disp, 1, &accum_views[0]),
                bind(bgl_disp, 1, &accum_views[1]),
            ],
            _accum: accum,
            depth,
            accum_views,
        }
    }
}

/// Group 0 with a 1×1 texture array and zero basic tables, for drawing before a
/// material is loaded.
fn empty_scene_bind(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    bgl0: &wgpu::BindGroupLayout,
    frame: &wgpu::Buffer,
) -> wgpu::BindGroup {
    let tex = upload_layers(device, queue, 1, 1, &vec![vec![[0.0; 4]]; 5]);
    let basic = basic_buffer(device, queue, &vec![0u8; tables::BASIC_UNIFORM_BYTES]);
    scene_bind(device, bgl0, frame, &basic, &tex)
}

fn basic_buffer(device: &wgpu::Device, queue: &wgpu::Queue, bytes: &[u8]) -> wgpu::Buffer {
    let buf = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("basic tables"),
        size: bytes.len() as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    queue.write_buffer(&buf, 0, bytes);
    buf
}

fn scene_bind(
    device: &wgpu::Device,
    bgl0: &wgpu::BindGroupLayout,
    frame: &wgpu::Buffer,
    basic: &wgpu::Buffer,
    tex: &wgpu::TextureView,
) -> wgpu::BindGroup {
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("scene"),
        layout: bgl0,
        entries: &[
            wgpu::BindGroupEntry {
                binding: 0,
                resource: frame.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 1,
                resource: basic.as_entire_binding(),
            },
            wgpu::BindGroupEntry {
                binding: 2,
                resource: wgpu::BindingResource::TextureView(tex),
            },
        ],
    })
}

/// An `Rgba32Float` 2-D array texture of `layers.len()` layers of `w × h` texels.
fn upload_layers(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    w: u32,
    h: u32,
    layers: &[Vec<[f32; 4]>],
) -> wgpu::TextureView {
    let size = wgpu::Extent3d {
        width: w,
        height: h,
        depth_or_array_layers: layers.len() as u32,
    };
    let tex = device.create_texture(&wgpu::TextureDescriptor {
        label: Some("material textures"),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    for (k, data) in layers.iter().enumerate() {
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &tex,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: 0,
                    y: 0,
                    z: k as u32,
                },
                aspect: wgpu::TextureAspect::All,
            },
            bytemuck::cast_slice(data),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(w * 16),
                rows_per_image: Some(h),
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
    }
    tex.create_view(&wgpu::TextureViewDescriptor {
        dimension: Some(wgpu::TextureViewDimension::D2Array),
        ..Default::default()
    })
}

impl Scene {
    fn new(
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        bgl0: &wgpu::BindGroupLayout,
        frame: &wgpu::Buffer,
        m: &Material,
    ) -> Result<Self, String> {
        let (w, h) = (m.width, m.height);
        if w < 2 || h < 2 {
            return Err(format!(
                "material textures are {w}×{h}: at least 2×2 needed"
            ));
        }
        let max_dim = device.limits().max_texture_dimension_2d as usize;
        if w > max_dim || h > max_dim {
            return Err(format!(
                "material textures are {w}×{h}: this GPU takes at most {max_dim} texels a side"
            ));
        }
        // Texture layers: the model's RGB textures, then (mask, height).
        let mut layers = Vec::with_capacity(5);
        for name in m.model.texture_names() {
            let t = m
                .textures
                .get(*name)
                .ok_or_else(|| format!("material has no texture {name:?}"))?;
            layers.push(t.data.iter().map(|c| [c[0], c[1], c[2], 1.0]).collect());
        }
        while layers.len() < AUX_LAYER as usize {
            layers.push(vec![[0.0; 4]; w * h]);
        }
        let aux: Vec<[f32; 4]> = (0..w * h)
            .map(|k| {
                let mask = if m.mask.data[k] >= 128 { 1.0 } else { 0.0 };
                [mask, m.height_mm.data[k], 0.0, 0.0]
            })
            .collect();
        layers.push(aux);
        let tex = upload_layers(device, queue, w as u32, h as u32, &layers);
        let basic_bytes = match m.model {
            ModelKind::Basic => tables::basic_uniform(m)?,
            ModelKind::Layered => vec![0u8; tables::BASIC_UNIFORM_BYTES],
        };
        let basic = basic_buffer(device, queue, &basic_bytes);
        let bind = scene_bind(device, bgl0, frame, &basic, &tex.clone());

        let (vertices, indices) = mesh(m);
        use wgpu::util::DeviceExt;
        let vb = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh vertices"),
            contents: bytemuck::cast_slice(&vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let ib = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh indices"),
            contents: bytemuck::cast_slice(&indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (k, &z) in m.height_mm.data.iter().enumerate() {
            if m.mask.data[k] >= 128 {
                lo = lo.min(z);
                hi = hi.max(z);
            }
        }
        if lo > hi {
            (lo, hi) = (0.0, 0.0);
        }
        let g = |n: &str| m.globals.get(n).copied().unwrap_or(0.0) as f32;
        let p = &m.object_plane;
        Ok(Self {
            model: m.model,
            vertices: vb,
            indices: ib,
            index_count: indices.len() as u32,
            bind,
            plane: [
                p.min[0] as f32,
                p.min[1] as f32,
                p.max[0] as f32,
                p.max[1] as f32,
            ],
            height_range: [lo, hi],
            layered: [
                g("g_front"),
                g("g_back"),
                g("roughness_front"),
                g("roughness_back"),
                g("ior"),
            ],
        })
    }
}

/// The displaced grid: vertices at texel centres (subsampled to at most `MESH_MAX` a
/// side), normals from central differences of the height map.
fn mesh(m: &Material) -> (Vec<Vertex>, Vec<u32>) {
    let (w, h) = (m.width, m.height);
    let step = w.max(h).div_ceil(MESH_MAX).max(1);
    let cols: Vec<usize> = (0..w).step_by(step).chain(std::iter::once(w - 1)).collect();
    let rows: Vec<usize> = (0..h).step_by(step).chain(std::iter::once(h - 1)).collect();
    let dedup = |v: Vec<usize>| {
        let mut v = v;
        v.dedup();
        v
    };
    let (cols, rows) = (dedup(cols), dedup(rows));
    let p = &m.object_plane;
    let (dx, dy) = (
        (p.max[0] - p.min[0]) / w as f64,
        (p.max[1] - p.min[1]) / h as f64,
    );
    let height = |i: usize, j: usize| f64::from(m.height_mm.get(i.min(w - 1), j.min(h - 1)));
    let mut vertices = Vec::with_capacity(cols.len() * rows.len());
    for &j in &rows {
        for &i in &cols {
            let x = p.min[0] + (i as f64 + 0.5) * dx;
            let y = p.max[1] - (j as f64 + 0.5) * dy;
            let (il, ir) = (i.saturating_sub(1), (i + 1).min(w - 1));
            let (ju, jd) = (j.saturating_sub(1), (j + 1).min(h - 1));
            let dzdx = (height(ir, j) - height(il, j)) / (((ir - il) as f64) * dx);
            // Rows go down in y.
            let dzdy = (height(i, ju) - height(i, jd)) / (((jd - ju) as f64) * dy);
            let n = Vec3::new(-dzdx as f32, -dzdy as f32, 1.0).normalize();
            vertices.push(Vertex {
                pos: [x as f32, y as f32, height(i, j) as f32],
                normal: n.to_array(),
                uv: [
                    ((i as f64 + 0.5) / w as f64) as f32,
                    ((j as f64 + 0.5) / h as f64) as f32,
                ],
            });
        }
    }
    let nc = cols.len() as u32;
    let mut indices = Vec::with_capacity((cols.len() - 1) * (rows.len() - 1) * 6);
    for r in 0..rows.len() as u32 - 1 {
        for c in 0..nc - 1 {
            let a = r * nc + c;
            let (b, d, e) = (a + 1, a + nc, a + nc + 1);
            indices.extend([a, d, b, b, d, e]);
        }
    }
    (vertices, indices)
}

/// A one-value channel between a callback and a future (no executor needed).
struct Oneshot<T> {
    inner: Arc<Mutex<(Option<T>, Option<Waker>)>>,
}

impl<T> Default for Oneshot<T> {
    fn default() -> Self {
        Self {
            inner: Arc::new(Mutex::new((None, None))),
        }
    }
}

impl<T> Clone for Oneshot<T> {
    fn clone(&self) -> Self {
        Self {
            inner: self.inner.clone(),
        }
    }
}

impl<T> Oneshot<T> {
    #[cfg(target_arch = "wasm32")]
    fn is_ready(&self) -> bool {
        self.inner.lock().map(|g| g.0.is_some()).unwrap_or(true)
    }

    fn send(&self, v: T) {
        if let Ok(mut g) = self.inner.lock() {
            g.0 = Some(v);
            if let Some(w) = g.1.take() {
                w.wake();
            }
        }
    }
}

impl<T> Future for Oneshot<T> {
    type Output = T;
    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<T> {
        match self.inner.lock() {
            Ok(mut g) => match g.0.take() {
                Some(v) => Poll::Ready(v),
                None => {
                    g.1 = Some(cx.waker().clone());
                    Poll::Pending
                }
            },
            Err(_) => Poll::Pending,
        }
    }
}

/// Lets the browser run for a couple of milliseconds (a `setTimeout` promise).
#[cfg(target_arch = "wasm32")]
async fn yield_to_browser() {
    let p = js_sys::Promise::new(&mut |resolve, _| {
        if let Some(w) = web_sys::window() {
            let _ = w.set_timeout_with_callback_and_timeout_and_arguments_0(&resolve, 2);
        }
    });
    let _ = wasm_bindgen_futures::JsFuture::from(p).await;
}
