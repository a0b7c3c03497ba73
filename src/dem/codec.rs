//! A small little-endian binary codec for state as plain bytes: the DEM world's
//! checkpoint ([`super::state`]) and the states of the layers around it (instruments,
//! tier) are written with [`Enc`] and read back with [`Dec`], which refuses truncated
//! or malformed input with the byte offset. Floats travel as their bits, so a state
//! read back is the state written, bit for bit. No files here: the checkpoint file
//! (framing, checksum, atomic write) is `io::checkpoint`'s.

use super::dim::Dim;

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct CodecError(pub String);

/// FNV-1a 64-bit hash of `bytes` (the checksum of saved piles and checkpoints).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Appends values to a byte buffer.
#[derive(Debug, Default)]
pub struct Enc(pub Vec<u8>);

impl Enc {
    /// One byte.
    pub fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    /// A flag as one byte (0 or 1).
    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }
    /// Four bytes.
    pub fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// Eight bytes.
    pub fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// A length or index as eight bytes.
    pub fn usize(&mut self, v: usize) {
        self.u64(v as u64);
    }
    /// The float's bits.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    /// Length, then UTF-8 bytes.
    pub fn str(&mut self, s: &str) {
        self.bytes(s.as_bytes());
    }
    /// Length, then the bytes.
    pub fn bytes(&mut self, b: &[u8]) {
        self.usize(b.len());
        self.0.extend_from_slice(b);
    }
    /// A flag, then the value when there is one.
    pub fn opt<T>(&mut self, v: &Option<T>, f: impl FnOnce(&mut Self, &T)) {
        self.bool(v.is_some());
        if let Some(v) = v {
            f(self, v);
        }
    }
    /// Length, then each element.
    pub fn seq<T>(&mut self, v: &[T], mut f: impl FnMut(&mut Self, &T)) {
        self.usize(v.len());
        for x in v {
            f(self, x);
        }
    }
    /// Floats.
    pub fn f64s(&mut self, v: &[f64]) {
        self.seq(v, |e, x| e.f64(*x));
    }
    /// Small integers.
    pub fn u32s(&mut self, v: &[u32]) {
        self.seq(v, |e, x| e.u32(*x));
    }
    /// A vector of dimension `D` ([`Dim::D`] components).
    pub fn v<D: Dim>(&mut self, v: &D::V) {
        for k in 0..D::D {
            self.f64(D::comp(v, k));
        }
    }
    /// An angular velocity of dimension `D` (wy in 2D, (wx, wy, wz) in 3D).
    pub fn w<D: Dim>(&mut self, w: &D::W) {
        for c in angular::<D>(w) {
            self.f64(c);
        }
    }
    /// Vectors of dimension `D`.
    pub fn vs<D: Dim>(&mut self, v: &[D::V]) {
        self.seq(v, |e, x| e.v::<D>(x));
    }
    /// Angular velocities of dimension `D`.
    pub fn ws<D: Dim>(&mut self, v: &[D::W]) {
        self.seq(v, |e, x| e.w::<D>(x));
    }
}

/// The components an angular velocity carries: wy in 2D, (wx, wy, wz) in 3D.
fn angular<D: Dim>(w: &D::W) -> Vec<f64> {
    let c = D::ang_xyz(w);
    if D::D == 3 { c.to_vec() } else { vec![c[1]] }
}

/// Reads values back from bytes written by [`Enc`].
#[derive(Debug)]
pub struct Dec<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Dec<'a> {
    /// A reader at the start of `b`.
    pub fn new(b: &'a [u8]) -> Self {
        Dec { b, at: 0 }
    }
    /// Bytes read so far.
    pub fn position(&self) -> usize {
        self.at
    }
    /// Fails unless every byte was read.
    pub fn end(&self) -> Result<(), CodecError> {
        if self.at == self.b.len() {
            Ok(())
        } else {
            Err(CodecError(format!(
                "{} trailing bytes after byte {}",
                self.b.len() - self.at,
                self.at
            )))
        }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        if n > self.b.len() - self.at {
            return Err(CodecError(format!(
                "truncated at byte {} ({n} more bytes expected)",
                self.at
            )));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    /// One byte.
    pub fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.take(1)?[0])
    }
    /// A flag.
    pub fn bool(&mut self) -> Result<bool, CodecError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(CodecError(format!(
                "byte {}: flag {v} is neither 0 nor 1",
                self.at - 1
            ))),
        }
    }
    /// Four bytes.
    pub fn u32(&mut self) -> Result<u32, CodecError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    /// Eight bytes.
    pub fn u64(&mut self) -> Result<u64, CodecError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    /// A length or index; refused when larger than the bytes left could hold, so a
    /// damaged length cannot ask for a huge allocation.
    pub fn usize(&mut self) -> Result<usize, CodecError> {
        let v = self.u64()?;
        if v > self.b.len() as u64 {
            return Err(CodecError(format!(
                "byte {}: length {v} exceeds the data",
                self.at - 8
            )));
        }
        Ok(v as usize)
    }
    /// The length of what follows (a sequence, bytes); refused when larger than the
    /// bytes left, since each element takes at least one, before it sizes anything.
    fn len(&mut self) -> Result<usize, CodecError> {
        let v = self.u64()?;
        let left = self.b.len() - self.at;
        if v > left as u64 {
            return Err(CodecError(format!(
                "byte {}: length {v} exceeds the {left} bytes left",
                self.at - 8
            )));
        }
        Ok(v as usize)
    }
    /// A float from its bits.
    pub fn f64(&mut self) -> Result<f64, CodecError> {
        Ok(f64::from_bits(self.u64()?))
    }
    /// A UTF-8 string.
    pub fn str(&mut self) -> Result<String, CodecError> {
        let at = self.at;
        String::from_utf8(self.bytes()?.to_vec())
            .map_err(|_| CodecError(format!("byte {at}: a text field is not UTF-8")))
    }
    /// Length-prefixed bytes.
    pub fn bytes(&mut self) -> Result<&'a [u8], CodecError> {
        let n = self.len()?;
        self.take(n)
    }
    /// An optional value.
    pub fn opt<T>(
        &mut self,
        f: impl FnOnce(&mut Self) -> Result<T, CodecError>,
    ) -> Result<Option<T>, CodecError> {
        Ok(if self.bool()? { Some(f(self)?) } else { None })
    }
    /// A sequence.
    pub fn seq<T>(
        &mut self,
        mut f: impl FnMut(&mut Self) -> Result<T, CodecError>,
    ) -> Result<Vec<T>, CodecError> {
        let n = self.len()?;
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(f(self)?);
        }
        Ok(out)
    }
    /// Floats.
    pub fn f64s(&mut self) -> Result<Vec<f64>, CodecError> {
        self.seq(|d| d.f64())
    }
    /// Small integers.
    pub fn u32s(&mut self) -> Result<Vec<u32>, CodecError> {
        self.seq(|d| d.u32())
    }
    /// A vector of dimension `D`.
    pub fn v<D: Dim>(&mut self) -> Result<D::V, CodecError> {
        let mut c = [0.0; 3];
        for x in c.iter_mut().take(D::D) {
            *x = self.f64()?;
        }
        Ok(if D::D == 3 {
            D::vec(c[0], c[1], c[2])
        } else {
            D::vec(c[0], 0.0, c[1])
        })
    }
    /// An angular velocity of dimension `D`.
    pub fn w<D: Dim>(&mut self) -> Result<D::W, CodecError> {
        Ok(if D::D == 3 {
            let (a, b, c) = (self.f64()?, self.f64()?, self.f64()?);
            D::ang(a, b, c)
        } else {
            D::ang(0.0, self.f64()?, 0.0)
        })
    }
    /// Vectors of dimension `D`.
    pub fn vs<D: Dim>(&mut self) -> Result<Vec<D::V>, CodecError> {
        self.seq(|d| d.v::<D>())
    }
    /// Angular velocities of dimension `D`.
    pub fn ws<D: Dim>(&mut self) -> Result<Vec<D::W>, CodecError> {
        self.seq(|d| d.w::<D>())
    }
}
