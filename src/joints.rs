//! The joint vocabulary every layer shares: the joint capacity [`MAX_JOINTS`] and the
//! per-joint torque command [`JointCommand`].
//!
//! Two helpers for the numbers the config gives per joint or per axis: [`exact_array`] (a
//! fixed-size array read from a config file refuses a wrong count instead of truncating it)
//! and [`Num`] (a number in an error message, readable at any magnitude).
//!
//! A leaf: it imports nothing from the crate, so the model, the controllers, fusion, the
//! safety supervisor and the simulator can all use it without depending on each other.

/// The most joints anything in the crate handles: models (stack scratch space is sized by
/// it), the fixed-capacity loop types, the collision detector, the safety supervisor and
/// the simulator.
pub const MAX_JOINTS: usize = 16;

/// Controller output: one actuator torque (N·m) or force (N) per joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointCommand {
    /// Number of joints in use.
    pub n: usize,
    /// Commanded torques; entries `n..` are zero.
    pub tau_nm: [f64; MAX_JOINTS],
}

impl JointCommand {
    /// A zero command for `n` joints (clamped to [`MAX_JOINTS`]).
    pub fn zeros(n: usize) -> Self {
        Self {
            n: n.min(MAX_JOINTS),
            tau_nm: [0.0; MAX_JOINTS],
        }
    }

    /// Torques in use.
    pub fn tau(&self) -> &[f64] {
        &self.tau_nm[..self.n.min(MAX_JOINTS)]
    }
}

/// Reads exactly `N` numbers (serde `deserialize_with`): serde's own `[f64; N]` lets the TOML
/// reader drop the numbers after the `N`th, so `[-2.8, 2.8, 99.0]` would silently be
/// `[-2.8, 2.8]`. A wrong count is refused as `expected N values, got M`.
pub fn exact_array<'de, D, const N: usize>(d: D) -> Result<[f64; N], D::Error>
where
    D: serde::Deserializer<'de>,
{
    struct Exact<const N: usize>;
    impl<'de, const N: usize> serde::de::Visitor<'de> for Exact<N> {
        type Value = [f64; N];

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            write!(f, "an array of {N} numbers")
        }

        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; N], A::Error> {
            let mut out = [0.0; N];
            let mut got = 0usize;
            while let Some(x) = seq.next_element::<f64>()? {
                if let Some(slot) = out.get_mut(got) {
                    *slot = x;
                }
                got += 1;
            }
            if got != N {
                return Err(serde::de::Error::custom(format!(
                    "expected {N} values, got {got}"
                )));
            }
            Ok(out)
        }
    }
    d.deserialize_seq(Exact::<N>)
}

/// [`exact_array`] for an optional key (with `#[serde(default)]`).
pub fn exact_array_opt<'de, D, const N: usize>(d: D) -> Result<Option<[f64; N]>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    exact_array(d).map(Some)
}

/// A number as an error message prints it: plain between 1e-3 and 1e6, in exponent form
/// outside (`1e300`, not 301 digits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let x = self.0;
        if x.is_finite() && x != 0.0 && !(1e-3..1e6).contains(&x.abs()) {
            write!(f, "{x:e}")
        } else {
            write!(f, "{x}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_readably_at_any_size() {
        assert_eq!(Num(1e300).to_string(), "1e300");
        assert_eq!(Num(-2.5e-7).to_string(), "-2.5e-7");
        assert_eq!(Num(20.0).to_string(), "20");
        assert_eq!(Num(0.05).to_string(), "0.05");
        assert_eq!(Num(0.0).to_string(), "0");
        assert_eq!(Num(f64::NAN).to_string(), "NaN");
        assert_eq!(Num(f64::INFINITY).to_string(), "inf");
    }

    #[derive(serde::Deserialize)]
    struct Pair {
        #[serde(deserialize_with = "exact_array")]
        v: [f64; 2],
    }

    #[test]
    fn a_fixed_array_refuses_a_wrong_count() {
        let ok: Pair = toml::from_str("v = [1, 2.5]").expect("two values");
        assert_eq!(ok.v, [1.0, 2.5]);
        for (text, got) in [("v = [1.0, 2.0, 99.0]", 3), ("v = [1.0]", 1), ("v = []", 0)] {
            let e = toml::from_str::<Pair>(text)
                .err()
                .map(|e| e.message().to_string());
            assert_eq!(e, Some(format!("expected 2 values, got {got}")), "{text}");
        }
    }

    #[test]
    fn zeros_is_clamped_to_the_capacity() {
        assert_eq!(JointCommand::zeros(3).tau(), &[0.0; 3]);
        assert_eq!(JointCommand::zeros(MAX_JOINTS + 5).n, MAX_JOINTS);
    }
}
