//! False-colour error maps (relative errors of held-out renders), with the viridis colour
//! map of [`super::pictures`].

use super::pictures::viridis;
use crate::image::FloatImage;

/// A picture `(width, height, rgb)`.
pub type Picture = (usize, usize, Vec<u8>);

/// An error map (relative errors, 0 outside the object) with `max` as the top of the scale.
pub fn error_map_picture(map: &FloatImage, max: f64) -> Picture {
    let mut rgb = Vec::with_capacity(map.data.len() * 3);
    for &v in &map.data {
        rgb.extend_from_slice(&viridis(f64::from(v) / max.max(1e-12)));
    }
    (map.width, map.height, rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_maps_saturate_at_their_maximum() {
        let mut m = FloatImage::new(3, 1);
        m.data = vec![0.0, 0.5, 2.0];
        let (w, h, rgb) = error_map_picture(&m, 1.0);
        assert_eq!((w, h, rgb.len()), (3, 1, 9));
        assert_eq!(&rgb[6..9], &viridis(1.0));
        assert_eq!(&rgb[0..3], &viridis(0.0));
    }
}
