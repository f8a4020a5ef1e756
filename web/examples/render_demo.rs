//! Renders the page's demo view natively (first Vulkan adapter: llvmpipe in CI) with the
//! viewer's own renderer, as raw RGBA8 — the reference the end-to-end test compares the
//! browser's canvas with.
//!
//! `cargo run -p lamina-web --example render_demo -- <basic|layered> <width> <height> <out.rgba> [frames]`

use lamina_core::material::ModelKind;
use lamina_web::viewer::Renderer;

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err(
            "usage: render_demo <basic|layered> <width> <height> <out.rgba> [frames]".into(),
        );
    }
    let model = match args[0].as_str() {
        "basic" => ModelKind::Basic,
        "layered" => ModelKind::Layered,
        m => return Err(format!("unknown model {m:?}")),
    };
    let num = |s: &str| s.parse::<u32>().map_err(|e| format!("{s:?}: {e}"));
    let (w, h) = (num(&args[1])?, num(&args[2])?);
    let frames = args.get(4).map(|s| num(s)).transpose()?.unwrap_or(1).max(1);
    // The page's demo: the example leaf at 128 texels, seed 1.
    let m =
        lamina_core::examples::make("example:leaf", model, 128, 1).map_err(|e| e.to_string())?;
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::VULKAN;
    let instance = wgpu::Instance::new(desc);
    let adapter = pollster::block_on(instance.request_adapter(&Default::default()))
        .map_err(|e| format!("no adapter: {e}"))?;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .map_err(|e| format!("no device: {e}"))?;
    let mut r = Renderer::new(device, queue, w, h);
    r.set_material(&m)?;
    let mut rgba = Vec::new();
    for _ in 0..frames {
        rgba = pollster::block_on(r.read_rgba())?;
    }
    std::fs::write(&args[3], rgba).map_err(|e| format!("{}: {e}", args[3]))?;
    eprintln!(
        "{} ({} samples) → {}",
        adapter.get_info().name,
        r.samples(),
        args[3]
    );
    Ok(())
}
