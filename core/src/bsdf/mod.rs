//! Scattering building blocks (GGX, Smith, Fresnel, the rough dielectric interface,
//! Henyey–Greenstein) and the basic two-sided model.

pub mod basic;
