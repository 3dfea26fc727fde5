//! NumPy 2 scalar arithmetic (NEP 50 promotion), just enough to mirror gymnasium's
//! MountainCarContinuous step exactly.
//!
//! That step mixes Python floats, `np.float64` and `np.float32` scalars (its state is stored as
//! float32), and under NEP 50 the precision of each operation depends on the operand types: a
//! float32 combined with a Python float is computed in float32 (the Python float is first
//! rounded to float32), combined with a float64 in float64. Comparisons follow the same rule.
//! The differences are below float32 resolution, but once the state is rounded to float32 they
//! show as one-ulp (about 6e-8) differences, far above the 1e-9 the port is tested to.

/// A scalar as NumPy 2 sees it: a Python float (weakly typed), an `np.float64` or an
/// `np.float32`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Np {
    Py(f64),
    F64(f64),
    F32(f32),
}

/// Which precision an operation between two scalars runs in.
#[derive(Clone, Copy)]
enum Kind {
    Py,
    F64,
    F32,
}

fn kind(a: Np, b: Np) -> Kind {
    match (a, b) {
        (Np::Py(_), Np::Py(_)) => Kind::Py,
        (Np::F32(_), Np::F32(_)) | (Np::F32(_), Np::Py(_)) | (Np::Py(_), Np::F32(_)) => Kind::F32,
        _ => Kind::F64,
    }
}

impl Np {
    /// The value, widened to f64 (exact for every variant).
    pub(crate) fn value(self) -> f64 {
        match self {
            Np::Py(x) | Np::F64(x) => x,
            Np::F32(x) => f64::from(x),
        }
    }

    /// The value as NumPy would convert it to float32 (round to nearest, ties to even).
    pub(crate) fn to_f32(self) -> f32 {
        match self {
            Np::Py(x) | Np::F64(x) => x as f32,
            Np::F32(x) => x,
        }
    }

    fn binary(self, other: Np, f64_op: fn(f64, f64) -> f64, f32_op: fn(f32, f32) -> f32) -> Np {
        match kind(self, other) {
            Kind::Py => Np::Py(f64_op(self.value(), other.value())),
            Kind::F64 => Np::F64(f64_op(self.value(), other.value())),
            Kind::F32 => Np::F32(f32_op(self.to_f32(), other.to_f32())),
        }
    }

    pub(crate) fn add(self, other: Np) -> Np {
        self.binary(other, |a, b| a + b, |a, b| a + b)
    }

    pub(crate) fn sub(self, other: Np) -> Np {
        self.binary(other, |a, b| a - b, |a, b| a - b)
    }

    pub(crate) fn mul(self, other: Np) -> Np {
        self.binary(other, |a, b| a * b, |a, b| a * b)
    }

    /// Compares in the precision NumPy would use; `None` when either side is NaN.
    pub(crate) fn cmp(self, other: Np) -> Option<std::cmp::Ordering> {
        match kind(self, other) {
            Kind::F32 => self.to_f32().partial_cmp(&other.to_f32()),
            Kind::Py | Kind::F64 => self.value().partial_cmp(&other.value()),
        }
    }

    pub(crate) fn gt(self, other: Np) -> bool {
        self.cmp(other) == Some(std::cmp::Ordering::Greater)
    }

    pub(crate) fn lt(self, other: Np) -> bool {
        self.cmp(other) == Some(std::cmp::Ordering::Less)
    }

    pub(crate) fn ge(self, other: Np) -> bool {
        matches!(
            self.cmp(other),
            Some(std::cmp::Ordering::Greater | std::cmp::Ordering::Equal)
        )
    }

    pub(crate) fn eq(self, other: Np) -> bool {
        self.cmp(other) == Some(std::cmp::Ordering::Equal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float32_with_python_float_rounds_the_python_float_first() {
        // 0.45 as float32 is 0.449999988...: equal in float32, smaller in float64.
        let x = Np::F32(0.45_f32);
        assert!(x.ge(Np::Py(0.45)));
        assert!(!Np::F64(x.value()).ge(Np::Py(0.45)));
        // float32 + float64 widens; float32 + Python float stays float32.
        assert!(matches!(x.add(Np::F64(0.1)), Np::F64(_)));
        assert!(matches!(x.add(Np::Py(0.1)), Np::F32(_)));
        assert_eq!(x.add(Np::Py(0.1)), Np::F32(0.45_f32 + 0.1_f32));
        assert!(matches!(Np::Py(1.0).mul(Np::Py(2.0)), Np::Py(_)));
        assert!(!Np::Py(f64::NAN).ge(Np::Py(0.0)));
    }
}
