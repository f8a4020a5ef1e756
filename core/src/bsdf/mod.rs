//! Scattering building blocks (GGX, Smith, Fresnel, the rough dielectric interface,
//! Henyey–Greenstein) and the basic two-sided model.
//!
//! The interface of pbrt-v4 and Mitsuba 3 in an explicit local frame (`+z` = the front
//! side's normal, directions pointing away from the surface): `eval` gives the value in
//! 1/sr without cosine, `sample` a direction with weight `f |cos| / pdf`, `pdf` its density.

pub mod basic;
#[cfg(test)]
mod chi2_tests;
pub mod dielectric;
pub mod fresnel;
pub mod ggx;
pub mod hg;
