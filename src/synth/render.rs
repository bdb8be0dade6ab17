//! The render pass of `pairloc synth` (`shaders/synth.wgsl`).

use super::scene::{Room, Scene};
use crate::error::{Error, Result};
use crate::geometry::Pose;
use crate::gpu::Gpu;
use crate::rng::SplitMix64;
use wgpu::util::DeviceExt;

pub use crate::geometry::camera::Intrinsics;

/// Lights of one sequence: the room's, each scaled and tinted by the seed.
#[derive(Clone, Debug)]
pub struct Lighting {
    pub ambient: [f32; 3],
    pub lights: Vec<super::scene::Light>,
}

impl Lighting {
    pub fn for_sequence(room: &Room, seed: u64) -> Self {
        let mut rng = SplitMix64(seed ^ 0x5EED);
        let mut r = move || rng.uniform_f32();
        let lights = room
            .lights
            .iter()
            .map(|l| {
                let mut l = *l;
                l.intensity *= 0.5 + r();
                l.color = [l.color[0] * (0.85 + 0.15 * r()), l.color[1], l.color[2] * (0.8 + 0.2 * r())];
                l
            })
            .collect();
        let a = 0.08 + 0.08 * r();
        Lighting { ambient: [a, a, a * 1.05], lights }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameUniform {
    world_to_camera: [[f32; 4]; 4],
    intrinsics: [f32; 4],
    viewport: [f32; 4],
    ambient: [f32; 4],
    light_position: [[f32; 4]; 4],
    light_color: [[f32; 4]; 4],
}

/// One rendered frame, read back: RGBA8 colour, depth along the optical
/// axis in metres (0 where nothing was drawn), object ids.
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
    pub depth: Vec<f32>,
    pub object: Vec<u32>,
}

impl Frame {
    pub fn write_color(&self, path: &std::path::Path) -> Result<()> {
        let rgb: Vec<u8> = self.rgba.chunks(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
        image::save_buffer(path, &rgb, self.width, self.height, image::ColorType::Rgb8)
            .map_err(|e| Error::Image { path: path.to_path_buf(), reason: e.to_string() })
    }

    /// 16-bit PNG in millimetres, as 7-Scenes stores depth (0 = none).
    pub fn write_depth_mm(&self, path: &std::path::Path) -> Result<()> {
        let mm: Vec<u16> = self.depth.iter().map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16).collect();
        let img = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(self.width, self.height, mm).expect("size matches");
        img.save(path).map_err(|e| Error::Image { path: path.to_path_buf(), reason: e.to_string() })
    }
}

const NEAR: f32 = 0.05;
const FAR: f32 = 100.0;

pub struct Renderer {
    width: u32,
    height: u32,
    pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    uniform: wgpu::Buffer,
    vertex_count: u32,
    targets: [wgpu::Texture; 4], // colour, depth (R32F), object, depth-test
    readback: wgpu::Buffer,
    row_bytes: u32,
}

const FORMATS: [wgpu::TextureFormat; 3] = [wgpu::TextureFormat::Rgba8Unorm, wgpu::TextureFormat::R32Float, wgpu::TextureFormat::R32Uint];

impl Renderer {
    pub fn new(gpu: &Gpu, scene: &Scene, width: u32, height: u32) -> Result<Self> {
        if width == 0 || height == 0 || width > gpu.limits.max_texture_dimension_2d || height > gpu.limits.max_texture_dimension_2d {
            return Err(Error::Invalid(format!("image size {width}x{height} is not supported on {}", gpu.info.name)));
        }
        let device = &gpu.device;
        let module = gpu.shader("synth.wgsl", include_str!("../../shaders/synth.wgsl"));
        let targets: Vec<Option<wgpu::ColorTargetState>> =
            FORMATS.iter().map(|&format| Some(wgpu::ColorTargetState { format, blend: None, write_mask: wgpu::ColorWrites::ALL })).collect();
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("synth"),
            layout: None,
            vertex: wgpu::VertexState { module: &module, entry_point: Some("vs"), compilation_options: Default::default(), buffers: &[] },
            primitive: wgpu::PrimitiveState { cull_mode: None, ..Default::default() },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState { module: &module, entry_point: Some("fs"), compilation_options: Default::default(), targets: &targets }),
            multiview_mask: None,
            cache: None,
        });
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("synth vertices"),
            contents: bytemuck::cast_slice(&scene.vertices),
            usage: wgpu::BufferUsages::STORAGE,
        });
        let uniform = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("synth frame"),
            size: std::mem::size_of::<FrameUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: vertices.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: uniform.as_entire_binding() },
            ],
        });
        let texture = |format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: None,
                size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let copyable = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let targets = [
            texture(FORMATS[0], copyable),
            texture(FORMATS[1], copyable),
            texture(FORMATS[2], copyable),
            texture(wgpu::TextureFormat::Depth32Float, wgpu::TextureUsages::RENDER_ATTACHMENT),
        ];
        let row_bytes = (width * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
        let readback = gpu.readback_buffer(row_bytes as u64 * height as u64 * 3);
        Ok(Renderer { width, height, pipeline, bind_group, uniform, vertex_count: scene.vertices.len() as u32, targets, readback, row_bytes })
    }

    pub fn render(&mut self, gpu: &Gpu, pose: &Pose, k: &Intrinsics, lighting: &Lighting) -> Result<Frame> {
        let w2c = nalgebra::Matrix4::from(pose.rotation.inverse().to_homogeneous())
            * nalgebra::Matrix4::new_translation(&(-pose.center));
        let m = w2c.cast::<f32>();
        let mut u = FrameUniform {
            world_to_camera: [[0.0; 4]; 4],
            intrinsics: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            viewport: [self.width as f32, self.height as f32, NEAR, FAR],
            ambient: [lighting.ambient[0], lighting.ambient[1], lighting.ambient[2], 0.0],
            light_position: [[0.0; 4]; 4],
            light_color: [[0.0; 4]; 4],
        };
        for c in 0..4 {
            for r in 0..4 {
                u.world_to_camera[c][r] = m[(r, c)]; // column-major for WGSL
            }
        }
        for (i, l) in lighting.lights.iter().take(4).enumerate() {
            u.light_position[i] = [l.position.x as f32, l.position.y as f32, l.position.z as f32, l.intensity];
            u.light_color[i] = [l.color[0], l.color[1], l.color[2], 0.0];
        }
        gpu.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&u));
        let views: Vec<wgpu::TextureView> = self.targets.iter().map(|t| t.create_view(&Default::default())).collect();
        let mut encoder = gpu.device.create_command_encoder(&Default::default());
        {
            let attachments: Vec<Option<wgpu::RenderPassColorAttachment>> = views[..3]
                .iter()
                .map(|view| {
                    Some(wgpu::RenderPassColorAttachment {
                        view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::BLACK), store: wgpu::StoreOp::Store },
                    })
                })
                .collect();
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("synth"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &views[3],
                    depth_ops: Some(wgpu::Operations { load: wgpu::LoadOp::Clear(1.0), store: wgpu::StoreOp::Discard }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.draw(0..self.vertex_count, 0..1);
        }
        let plane = self.row_bytes as u64 * self.height as u64;
        for (i, t) in self.targets[..3].iter().enumerate() {
            encoder.copy_texture_to_buffer(
                t.as_image_copy(),
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.readback,
                    layout: wgpu::TexelCopyBufferLayout { offset: plane * i as u64, bytes_per_row: Some(self.row_bytes), rows_per_image: Some(self.height) },
                },
                wgpu::Extent3d { width: self.width, height: self.height, depth_or_array_layers: 1 },
            );
        }
        gpu.queue.submit([encoder.finish()]);
        let words = gpu.read_f32(&self.readback, (plane * 3 / 4) as usize)?;
        let bytes: &[u8] = bytemuck::cast_slice(&words);
        let rows = |i: usize| -> Vec<u8> {
            (0..self.height as usize)
                .flat_map(|y| {
                    let start = i * plane as usize + y * self.row_bytes as usize;
                    bytes[start..start + self.width as usize * 4].iter().copied()
                })
                .collect()
        };
        let depth_bytes = rows(1);
        let object_bytes = rows(2);
        Ok(Frame {
            width: self.width,
            height: self.height,
            rgba: rows(0),
            depth: bytemuck::pod_collect_to_vec::<u8, f32>(&depth_bytes),
            object: bytemuck::pod_collect_to_vec::<u8, u32>(&object_bytes),
        })
    }
}
