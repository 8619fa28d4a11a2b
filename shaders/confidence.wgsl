// The soft-argmin's confidence, shared by soft_argmin.wgsl and deconv_soft_argmin.wgsl (the registry
// appends this file to each, so that compiler messages keep the kernel file's own line numbers).

// Abramowitz & Stegun 7.1.26 (|error| <= 1.5e-7), x >= 0
fn erf_pos(x: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.3275911 * x);
    let y = ((((1.061405429 * t - 1.453152027) * t + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t;
    return 1.0 - y * exp(-x * x);
}

// The confidence from the moments about the mode a: s1 = sum (d - a) e, s2 = sum (d - a)^2 e, s = sum e.
// sigma is the softmax's standard deviation in levels (px); the confidence is the mass a Gaussian of that
// sigma holds within ±2 levels of its mean, erf(2 / (sigma sqrt 2)).
fn confidence(s: f32, s1: f32, s2: f32) -> f32 {
    let mu = s1 / s;
    let sigma = sqrt(max(s2 / s - mu * mu, 0.0));
    return erf_pos(1.4142135 / max(sigma, 1e-4));
}
