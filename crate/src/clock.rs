//! A monotonic clock in milliseconds for benchmarks and the page's timing display:
//! `std::time::Instant` natively, `performance.now()` in wasm (where `Instant` panics).

/// Milliseconds since an arbitrary origin fixed for the process (native) or the page (wasm).
#[cfg(not(target_arch = "wasm32"))]
pub fn now_ms() -> f64 {
    use std::sync::OnceLock;
    use std::time::Instant;
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    ORIGIN.get_or_init(Instant::now).elapsed().as_secs_f64() * 1e3
}

#[cfg(target_arch = "wasm32")]
mod js {
    use wasm_bindgen::prelude::*;
    #[wasm_bindgen]
    extern "C" {
        #[wasm_bindgen(js_namespace = performance, js_name = now)]
        pub fn performance_now() -> f64;
    }
}

/// Milliseconds since the page (or Node process) started.
#[cfg(target_arch = "wasm32")]
pub fn now_ms() -> f64 {
    js::performance_now()
}
