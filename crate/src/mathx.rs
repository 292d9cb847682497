//! Transcendental functions through `libm`, so that results are bit-identical natively and in wasm
//! (std's `f32::sin` calls the platform's libm natively and a compiled-in one in wasm, which may
//! round differently). Square roots, products and sums are IEEE-exact everywhere and need no help.

/// `sin(x)`.
pub fn sin(x: f32) -> f32 {
    libm::sinf(x)
}
/// `cos(x)`.
pub fn cos(x: f32) -> f32 {
    libm::cosf(x)
}
/// `tan(x)`.
pub fn tan(x: f32) -> f32 {
    libm::tanf(x)
}
/// `atan2(y, x)`.
pub fn atan2(y: f32, x: f32) -> f32 {
    libm::atan2f(y, x)
}
/// `asin(x)`, with `x` clamped to `[-1, 1]`.
pub fn asin(x: f32) -> f32 {
    libm::asinf(x.clamp(-1.0, 1.0))
}
/// `exp(x)`.
pub fn exp(x: f32) -> f32 {
    libm::expf(x)
}
/// `ln(x)`.
pub fn ln(x: f32) -> f32 {
    libm::logf(x)
}
/// `exp(x)`, f64.
pub fn exp64(x: f64) -> f64 {
    libm::exp(x)
}
/// `ln(x)`, f64.
pub fn ln64(x: f64) -> f64 {
    libm::log(x)
}
/// `sqrt(x² + y²)` (std's `hypot` goes through the platform libm).
pub fn hypot(x: f32, y: f32) -> f32 {
    (x * x + y * y).sqrt()
}
