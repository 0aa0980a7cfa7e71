//! Scalar searches shared by the analyses: a sign-change root by bisection, a maximum by golden
//! section. Pure computation.

/// A root of `f` in `[a, b]` where `f(a)` and `f(b)` differ in sign (or the nearer end if not).
pub fn bisect(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let mut fa = f(a);
    if fa == 0.0 {
        return a;
    }
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        let fm = f(m);
        if (fm < 0.0) == (fa < 0.0) {
            a = m;
            fa = fm;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}

/// Where a unimodal `f` is largest on `[a, b]`, by golden-section search (to 1e−12 relative).
pub fn golden_argmax(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..80 {
        if (b - a) <= 1e-12 * b.abs().max(1e-300) {
            break;
        }
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bisect_and_golden_find_what_they_should() {
        assert!((bisect(|x| x * x - 2.0, 1.0, 2.0) - 2f64.sqrt()).abs() < 1e-12);
        assert!((golden_argmax(|x| -(x - 0.3).powi(2), 0.0, 1.0) - 0.3).abs() < 1e-6);
    }
}
