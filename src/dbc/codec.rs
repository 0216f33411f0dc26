//! The bit codec: where a signal's bits sit in a payload, and how to read and write them.
//!
//! DBC numbers bits in two ways:
//!
//! - Intel (`@1`, little-endian): the start bit is the signal's least significant bit, in linear
//!   numbering (`byte * 8 + bit`, bit 0 = LSB of the byte). Higher bits go to higher bit numbers
//!   and spill into the following bytes.
//! - Motorola (`@0`, big-endian): the start bit is the signal's **most** significant bit in the
//!   same "sawtooth" numbering. Lower bits go to lower bit numbers within a byte and continue at
//!   bit 7 of the following byte. In big-endian linear numbering (position `k` is byte `k / 8`,
//!   bit `7 - k % 8`) the signal is the contiguous range `msb .. msb + len`, where
//!   `msb = (start / 8) * 8 + (7 - start % 8)`.
//!
//! Both cases reduce to one window read from a zero-padded copy of the payload: Intel reads it
//! little-endian, Motorola big-endian, and the signal is then a shift and a mask. The window is
//! 64 bits when the signal fits in the 8 bytes from its first byte, else 128 bits (a signal of
//! at most 64 bits starting anywhere within a byte fits in 72 bits).

/// Payload bytes plus the padding that lets a 16-byte window start at any payload byte.
pub const PADDED_LEN: usize = 64 + 16;

/// The byte order of a signal.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Hash)]
pub enum ByteOrder {
    /// Intel, `@1`: the start bit is the least significant bit.
    LittleEndian,
    /// Motorola, `@0`: the start bit is the most significant bit (sawtooth numbering).
    BigEndian,
}

/// Why a signal layout cannot be placed in a payload.
#[derive(Clone, Copy, PartialEq, Eq, Debug, thiserror::Error)]
pub enum LayoutError {
    #[error("a signal must be 1 to 64 bits long, not {0}")]
    BadLength(u64),
    #[error("the signal needs bits up to {needed_bits}, but the message has only {available_bits}")]
    BeyondMessage {
        needed_bits: u64,
        available_bits: u64,
    },
}

/// A signal's position, precompiled into a window offset, a shift and a mask.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub struct BitLayout {
    /// First payload byte of the window.
    byte: u8,
    /// Right shift that brings the signal's LSB to bit 0 of the window value.
    shift: u8,
    /// Whether the signal needs the 128-bit window (it reaches past the 8th window byte);
    /// otherwise a 64-bit window is used and `shift` is relative to it.
    wide: bool,
    /// Length in bits (1..=64).
    len: u8,
    order: ByteOrder,
    /// `len` low bits set.
    mask: u64,
    /// Whether the signal lies in the payload's first 8 bytes, so that it can be read from
    /// and written to one [`Word`].
    in_word: bool,
    /// For `in_word` signals: the right shift that brings the signal's LSB to bit 0 of the
    /// first 8 bytes read little-endian (Intel) or big-endian (Motorola).
    word_shift: u8,
}

/// A payload's first 8 bytes (zero-padded), read little-endian and big-endian once, for
/// [`BitLayout::extract_word`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Word([u64; 2]);

impl Word {
    /// The first 8 bytes of `data`, zero-padded when it is shorter.
    #[inline]
    pub fn new(data: &[u8]) -> Self {
        let mut b = [0u8; 8];
        let n = data.len().min(8);
        b[..n].copy_from_slice(&data[..n]);
        let le = u64::from_le_bytes(b);
        Word([le, le.swap_bytes()])
    }

    /// From the 8 bytes as a little-endian integer.
    #[inline]
    pub fn from_le(le: u64) -> Self {
        Word([le, le.swap_bytes()])
    }

    /// The 8 bytes as a little-endian integer.
    #[inline]
    pub fn le(&self) -> u64 {
        self.0[0]
    }
}

impl BitLayout {
    /// Places a signal of `len` bits with DBC start bit `start_bit` in a payload of
    /// `payload_len` bytes.
    pub fn new(
        start_bit: u64,
        len: u64,
        order: ByteOrder,
        payload_len: usize,
    ) -> Result<Self, LayoutError> {
        if len == 0 || len > 64 {
            return Err(LayoutError::BadLength(len));
        }
        let available_bits = payload_len as u64 * 8;
        // First and one-past-last positions in the numbering of the byte order.
        let first = match order {
            ByteOrder::LittleEndian => start_bit,
            ByteOrder::BigEndian => (start_bit / 8) * 8 + (7 - start_bit % 8),
        };
        let end = first.saturating_add(len);
        if end > available_bits || payload_len > 64 {
            return Err(LayoutError::BeyondMessage {
                needed_bits: end,
                available_bits,
            });
        }
        let byte = (first / 8) as u8;
        let in_byte = (first % 8) as u8;
        let len8 = len as u8;
        let wide = u32::from(in_byte) + len as u32 > 64;
        let width: u8 = if wide { 128 } else { 64 };
        let shift = match order {
            ByteOrder::LittleEndian => in_byte,
            // The window's MSB is big-endian position byte*8; the signal's LSB is at
            // in_byte + len - 1 from there, i.e. bit width-1 - (in_byte + len - 1) of the window.
            ByteOrder::BigEndian => width - in_byte - len8,
        };
        let mask = if len == 64 {
            u64::MAX
        } else {
            (1u64 << len) - 1
        };
        // In the first 8 bytes: as a window starting at byte 0. The window of `byte` is the
        // word shifted by 8 * byte toward the window's start: left in the LE reading's
        // numbering of the bytes after it, i.e. the shift grows (Intel) or shrinks (Motorola).
        let in_word = end <= 64;
        let word_shift = match order {
            _ if !in_word => 0,
            ByteOrder::LittleEndian => byte * 8 + shift,
            ByteOrder::BigEndian => shift - byte * 8,
        };
        Ok(BitLayout {
            byte,
            shift,
            wide,
            len: len8,
            order,
            mask,
            in_word,
            word_shift,
        })
    }

    /// Length in bits.
    pub fn len(&self) -> u32 {
        u32::from(self.len)
    }

    /// Always false: a layout has at least one bit.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The byte order.
    pub fn order(&self) -> ByteOrder {
        self.order
    }

    fn window(&self, buf: &[u8; PADDED_LEN]) -> u128 {
        let b = usize::from(self.byte);
        let mut w = [0u8; 16];
        w.copy_from_slice(&buf[b..b + 16]);
        match self.order {
            ByteOrder::LittleEndian => u128::from_le_bytes(w),
            ByteOrder::BigEndian => u128::from_be_bytes(w),
        }
    }

    fn store_window(&self, buf: &mut [u8; PADDED_LEN], v: u128) {
        let b = usize::from(self.byte);
        let bytes = match self.order {
            ByteOrder::LittleEndian => v.to_le_bytes(),
            ByteOrder::BigEndian => v.to_be_bytes(),
        };
        buf[b..b + 16].copy_from_slice(&bytes);
    }

    fn window64(&self, buf: &[u8; PADDED_LEN]) -> u64 {
        let b = usize::from(self.byte);
        let mut w = [0u8; 8];
        w.copy_from_slice(&buf[b..b + 8]);
        match self.order {
            ByteOrder::LittleEndian => u64::from_le_bytes(w),
            ByteOrder::BigEndian => u64::from_be_bytes(w),
        }
    }

    fn store_window64(&self, buf: &mut [u8; PADDED_LEN], v: u64) {
        let b = usize::from(self.byte);
        let bytes = match self.order {
            ByteOrder::LittleEndian => v.to_le_bytes(),
            ByteOrder::BigEndian => v.to_be_bytes(),
        };
        buf[b..b + 8].copy_from_slice(&bytes);
    }

    /// The signal's raw bits (zero-extended) from a padded payload.
    #[inline]
    pub fn extract(&self, buf: &[u8; PADDED_LEN]) -> u64 {
        if self.wide {
            ((self.window(buf) >> self.shift) as u64) & self.mask
        } else {
            (self.window64(buf) >> self.shift) & self.mask
        }
    }

    /// Whether the signal lies in the payload's first 8 bytes ([`BitLayout::extract_word`]).
    #[inline]
    pub fn in_word(&self) -> bool {
        self.in_word
    }

    /// The signal's raw bits (zero-extended) from the payload's first 8 bytes; only for a
    /// signal that lies in them ([`BitLayout::in_word`]), else meaningless.
    #[inline]
    pub fn extract_word(&self, w: &Word) -> u64 {
        let v = match self.order {
            ByteOrder::LittleEndian => w.0[0],
            ByteOrder::BigEndian => w.0[1],
        };
        (v >> (self.word_shift & 63)) & self.mask
    }

    /// Writes the low `len` bits of `raw` into the first 8 bytes, leaving every other bit as
    /// it was (as [`BitLayout::insert`]); only for a signal that lies in them.
    #[inline]
    pub fn insert_word(&self, w: &mut Word, raw: u64) {
        let sh = self.word_shift & 63;
        let m = self.mask << sh;
        let v = (raw & self.mask) << sh;
        let le = match self.order {
            ByteOrder::LittleEndian => (w.0[0] & !m) | v,
            ByteOrder::BigEndian => (w.0[0] & !m.swap_bytes()) | v.swap_bytes(),
        };
        *w = Word::from_le(le);
    }

    /// Writes the low `len` bits of `raw` into a padded payload, leaving every other bit as it was.
    #[inline]
    pub fn insert(&self, buf: &mut [u8; PADDED_LEN], raw: u64) {
        if !self.wide {
            let m = self.mask << self.shift;
            let w = self.window64(buf);
            let v = (w & !m) | ((raw & self.mask) << self.shift);
            self.store_window64(buf, v);
            return;
        }
        let m = u128::from(self.mask) << self.shift;
        let w = self.window(buf);
        let v = (w & !m) | ((u128::from(raw & self.mask) << self.shift) & m);
        self.store_window(buf, v);
    }

    /// The payload bits the signal occupies, as a 512-bit set (bit `byte * 8 + bit`).
    pub fn occupied(&self) -> [u64; 8] {
        let mut buf = [0u8; PADDED_LEN];
        self.insert(&mut buf, u64::MAX);
        let mut out = [0u64; 8];
        for (i, chunk) in buf[..64].chunks_exact(8).enumerate() {
            let mut a = [0u8; 8];
            a.copy_from_slice(chunk);
            out[i] = u64::from_le_bytes(a);
        }
        out
    }
}

/// Sign-extends the low `len` bits of `raw`.
#[inline]
pub fn sign_extend(raw: u64, len: u32) -> i64 {
    let s = 64 - len;
    ((raw << s) as i64) >> s
}

/// A slow, obviously correct reference: reads the signal bit by bit, following the DBC
/// numbering literally. Used by the tests to check [`BitLayout`].
pub fn reference_extract(data: &[u8], start_bit: u64, len: u64, order: ByteOrder) -> Option<u64> {
    let mut v: u64 = 0;
    let bit = |pos: u64| -> Option<u64> {
        let byte = data.get(usize::try_from(pos / 8).ok()?)?;
        Some(u64::from((byte >> (pos % 8)) & 1))
    };
    match order {
        ByteOrder::LittleEndian => {
            for i in 0..len {
                v |= bit(start_bit + i)? << i;
            }
        }
        ByteOrder::BigEndian => {
            // Walk from the MSB down: within a byte toward bit 0, then to bit 7 of the next byte.
            let mut pos = start_bit;
            for i in (0..len).rev() {
                v |= bit(pos)? << i;
                if pos.is_multiple_of(8) {
                    pos += 15;
                } else {
                    pos -= 1;
                }
            }
        }
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn padded(data: &[u8]) -> [u8; PADDED_LEN] {
        let mut b = [0u8; PADDED_LEN];
        b[..data.len()].copy_from_slice(data);
        b
    }

    #[test]
    fn intel_spans_bytes() {
        let l = BitLayout::new(4, 12, ByteOrder::LittleEndian, 8).expect("fits");
        let b = padded(&[0xA0, 0xCB, 0, 0, 0, 0, 0, 0]);
        assert_eq!(l.extract(&b), 0xCBA);
    }

    #[test]
    fn motorola_start_is_msb_in_sawtooth_numbering() {
        // Start bit 7 (MSB of byte 0), 16 bits: bytes 0 and 1, big-endian.
        let l = BitLayout::new(7, 16, ByteOrder::BigEndian, 8).expect("fits");
        assert_eq!(l.extract(&padded(&[0x12, 0x34])), 0x1234);
        // Start bit 3, 8 bits: low nibble of byte 0 then high nibble of byte 1.
        let l = BitLayout::new(3, 8, ByteOrder::BigEndian, 8).expect("fits");
        assert_eq!(l.extract(&padded(&[0x0A, 0xB0])), 0xAB);
        assert_eq!(
            reference_extract(&[0x0A, 0xB0], 3, 8, ByteOrder::BigEndian),
            Some(0xAB)
        );
    }

    #[test]
    fn full_width_and_limits() {
        let l = BitLayout::new(0, 64, ByteOrder::LittleEndian, 8).expect("fits");
        assert_eq!(l.extract(&padded(&[0xFF; 8])), u64::MAX);
        assert!(BitLayout::new(1, 64, ByteOrder::LittleEndian, 8).is_err());
        assert!(BitLayout::new(7, 64, ByteOrder::BigEndian, 8).is_ok());
        assert!(BitLayout::new(6, 64, ByteOrder::BigEndian, 8).is_err());
        assert!(BitLayout::new(448, 64, ByteOrder::LittleEndian, 64).is_ok());
        assert!(BitLayout::new(0, 0, ByteOrder::LittleEndian, 8).is_err());
        assert!(BitLayout::new(0, 65, ByteOrder::LittleEndian, 16).is_err());
        assert!(BitLayout::new(u64::MAX, 8, ByteOrder::LittleEndian, 8).is_err());
    }

    /// Every placement in an 8-byte payload: a signal in the first 8 bytes reads and writes
    /// the same through a [`Word`] as through the padded payload, on a few thousand payloads.
    #[test]
    fn word_path_agrees_with_the_window() {
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut checked = 0;
        for order in [ByteOrder::LittleEndian, ByteOrder::BigEndian] {
            for len in 1..=64u64 {
                for start in 0..64u64 {
                    for payload_len in [1usize, 4, 8, 12] {
                        let Ok(l) = BitLayout::new(start, len, order, payload_len) else {
                            continue;
                        };
                        // In the word exactly when the signal ends in the first 64 bits.
                        let first = match order {
                            ByteOrder::LittleEndian => start,
                            ByteOrder::BigEndian => (start / 8) * 8 + (7 - start % 8),
                        };
                        assert_eq!(l.in_word(), first + len <= 64, "{start} {len} {order:?}");
                        if !l.in_word() {
                            continue;
                        }
                        for _ in 0..8 {
                            let data = next().to_le_bytes();
                            let mut p = [0u8; 12];
                            p[..8].copy_from_slice(&data);
                            let p = &p[..payload_len];
                            let w = Word::new(p);
                            let buf = padded(p);
                            assert_eq!(l.extract_word(&w), l.extract(&buf));
                            let raw = next();
                            let mut w2 = w;
                            l.insert_word(&mut w2, raw);
                            let mut buf2 = buf;
                            l.insert(&mut buf2, raw);
                            assert_eq!(w2, Word::new(&buf2[..8]), "{start} {len} {order:?}");
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert!(checked > 10_000, "{checked}");
        // Past the first 8 bytes a signal is not in the word.
        let l = BitLayout::new(60, 8, ByteOrder::LittleEndian, 16).expect("fits");
        assert!(!l.in_word());
    }

    #[test]
    fn sign_extension() {
        assert_eq!(sign_extend(0xFF, 8), -1);
        assert_eq!(sign_extend(0x7F, 8), 127);
        assert_eq!(sign_extend(u64::MAX, 64), -1);
        assert_eq!(sign_extend(1, 1), -1);
    }
}
