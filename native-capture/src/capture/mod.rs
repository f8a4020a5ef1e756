//! The capture rig: cameras (Aravis), the LED controller (`leds.md`), the exposure-series
//! capture sequence (paper Sec. 4.2), the raw store, and processing into a bundle.

pub mod aravis_cam;
pub mod camera;
pub mod develop;
#[cfg(test)]
mod e2e_tests;
pub mod leds;
pub mod opencv;
pub mod rig;
pub mod sequence;
pub mod store;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A progress bar on stderr with the time left, in the style every long command uses.
pub fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    let style = ProgressStyle::with_template(&format!(
        "{{spinner}} [{{bar:30}}] {{pos}}/{{len}} {what} · {{elapsed}} elapsed, ~{{eta}} left · {{msg}}"
    ))
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    pb.set_style(style);
    pb.enable_steady_tick(std::time::Duration::from_millis(250));
    pb
}
