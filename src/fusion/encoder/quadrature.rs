//! Gray code, counter unwrap and A/B quadrature decoding (book §7.2.3.1, §7.2.3.2).

// ---------------------------------------------------------------------------------------------
// Gray code (§7.2.3.1)
// ---------------------------------------------------------------------------------------------

/// Binary → Gray code: g = b ^ (b >> 1) (§7.2.3.1 names the code; the conversion is standard).
#[inline]
pub const fn binary_to_gray(b: u32) -> u32 {
    b ^ (b >> 1)
}

/// Gray → binary: the prefix XOR from the MSB (§7.2.3.1). Done with a log₂(32) shift cascade,
/// equivalent to the loop `b = g; s = g >> 1; while s != 0 { b ^= s; s >>= 1 }`.
#[inline]
pub const fn gray_to_binary(g: u32) -> u32 {
    let mut b = g;
    b ^= b >> 16;
    b ^= b >> 8;
    b ^= b >> 4;
    b ^= b >> 2;
    b ^= b >> 1;
    b
}

// ---------------------------------------------------------------------------------------------
// Counter wrap-around (hardware counters wrap; not in the book's §7.2.3.2)
// ---------------------------------------------------------------------------------------------

/// Sign-extends the low `bits` bits of `raw` (1 ≤ bits ≤ 32; other widths are clamped into it).
#[inline]
pub fn sign_extend(raw: u32, bits: u8) -> i64 {
    let bits = u32::from(bits.clamp(1, 32));
    let shift = 64 - bits;
    ((u64::from(raw) << shift) as i64) >> shift
}

/// The signed change from `prev` to `now` of a `bits`-wide wrapping counter (1 ≤ bits ≤ 32).
///
/// The modular difference is taken in the counter's own width and sign-extended, so a step
/// across the wrap in either direction comes out small: for 8 bits, 250 → 3 is +9 and
/// 3 → 250 is −9. Correct as long as the true motion between two reads is less than half the
/// counter range (2^(bits−1) counts); a bigger jump is ambiguous and aliases.
#[inline]
pub fn counter_delta(prev: u32, now: u32, bits: u8) -> i64 {
    sign_extend(now.wrapping_sub(prev), bits)
}

// ---------------------------------------------------------------------------------------------
// A/B quadrature decoding (§7.2.3.2)
// ---------------------------------------------------------------------------------------------

/// The outcome of one A/B sample in [`QuadratureDecoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuadStep {
    /// No edge since the last sample.
    None,
    /// One edge forward (+1 count).
    Forward,
    /// One edge backward (−1 count).
    Backward,
    /// Both channels changed at once (00↔11 or 01↔10): a transition was missed. The count is
    /// left unchanged and the error counter incremented.
    Illegal,
}

/// ×4 quadrature decoder from the A/B channel levels: counts every edge of A and B, giving
/// 4·n_c counts per revolution (§7.2.3.2). The state sequence 00→01→11→10→00 counts +1 per step
/// (the book's "clockwise: B lags A" depends on the viewpoint and the wiring, so the
/// joint-level sign lives in [`CountDirection`](super::CountDirection)).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct QuadratureDecoder {
    state: Option<u8>,
    /// Accumulated counts.
    pub count: i64,
    /// Number of illegal (double-step) transitions seen.
    pub illegal_transitions: u64,
}

impl QuadratureDecoder {
    /// A decoder that takes its first sample as the starting state, with count 0.
    pub const fn new() -> Self {
        Self {
            state: None,
            count: 0,
            illegal_transitions: 0,
        }
    }

    /// Feeds one sample of the A and B levels.
    pub fn update(&mut self, a: bool, b: bool) -> QuadStep {
        // Position in the Gray sequence 00, 01, 11, 10 → 0, 1, 2, 3.
        let code = (u8::from(a) << 1) | u8::from(b);
        let pos = gray_to_binary(u32::from(code)) as u8; // 00→0, 01→1, 11→2, 10→3
        let Some(prev) = self.state else {
            self.state = Some(pos);
            return QuadStep::None;
        };
        let step = match pos.wrapping_sub(prev) & 3 {
            0 => QuadStep::None,
            1 => QuadStep::Forward,
            3 => QuadStep::Backward,
            _ => QuadStep::Illegal,
        };
        match step {
            QuadStep::Forward => self.count += 1,
            QuadStep::Backward => self.count -= 1,
            QuadStep::Illegal => self.illegal_transitions += 1,
            QuadStep::None => {}
        }
        self.state = Some(pos);
        step
    }
}
