//! The capture rig: cameras (Aravis), the LED controller (`leds.md`), the exposure-series
//! capture sequence (paper Sec. 4.2), the raw store, and processing into a bundle.

pub mod aravis_cam;
pub mod camera;
pub mod leds;
pub mod rig;
pub mod sequence;
pub mod store;
