//! The flat sample array of a light field in its stored type (f32, f16, or u16 steps of a
//! per-field scale), its conversions to and from the store's little-endian bytes, and the CPU
//! twin of the shaders' sample fetch (`shaders/shared/samples_*.wgsl`).

pub use super::store::SampleType;

/// The flat sample array in its stored type.
#[derive(Clone, Debug)]
pub enum SampleData {
    F32(Vec<f32>),
    F16(Vec<half::f16>),
    /// Quantized samples and the mm per step.
    U16(Vec<u16>, f32),
}

impl SampleData {
    /// The stored type.
    pub fn sample_type(&self) -> SampleType {
        match self {
            SampleData::F32(_) => SampleType::F32,
            SampleData::F16(_) => SampleType::F16,
            SampleData::U16(..) => SampleType::U16,
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        match self {
            SampleData::F32(v) => v.len(),
            SampleData::F16(v) => v.len(),
            SampleData::U16(v, _) => v.len(),
        }
    }

    /// Whether there is no sample.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The multiplier the shader applies (1 except for u16).
    pub fn scale(&self) -> f32 {
        match self {
            SampleData::U16(_, s) => *s,
            _ => 1.0,
        }
    }

    /// CPU twin of `fetch_sample` in `shaders/shared/samples_*.wgsl`: the value in mm.
    #[inline]
    pub fn fetch(&self, idx: usize) -> f32 {
        match self {
            SampleData::F32(v) => v[idx],
            SampleData::F16(v) => v[idx].to_f32(),
            SampleData::U16(v, s) => v[idx] as f32 * s,
        }
    }

    /// The first `n` samples and the rest (a two-material store's whole-density and bone
    /// channels).
    pub fn split_at(self, n: usize) -> (Self, Self) {
        fn halves<T: Clone>(mut v: Vec<T>, n: usize) -> (Vec<T>, Vec<T>) {
            let rest = v.split_off(n);
            (v, rest)
        }
        match self {
            SampleData::F32(v) => {
                let (a, b) = halves(v, n);
                (SampleData::F32(a), SampleData::F32(b))
            }
            SampleData::F16(v) => {
                let (a, b) = halves(v, n);
                (SampleData::F16(a), SampleData::F16(b))
            }
            SampleData::U16(v, s) => {
                let (a, b) = halves(v, n);
                (SampleData::U16(a, s), SampleData::U16(b, s))
            }
        }
    }

    /// Two channels of one type interleaved: `[self[0], other[0], self[1], other[1], ...]`.
    pub fn interleave(self, other: SampleData) -> crate::Result<Self> {
        fn zip<T: Copy>(a: Vec<T>, b: Vec<T>) -> Vec<T> {
            a.into_iter().zip(b).flat_map(|(x, y)| [x, y]).collect()
        }
        Ok(match (self, other) {
            (SampleData::F32(a), SampleData::F32(b)) if a.len() == b.len() => {
                SampleData::F32(zip(a, b))
            }
            (SampleData::F16(a), SampleData::F16(b)) if a.len() == b.len() => {
                SampleData::F16(zip(a, b))
            }
            (SampleData::U16(a, s), SampleData::U16(b, t)) if a.len() == b.len() && s == t => {
                SampleData::U16(zip(a, b), s)
            }
            _ => {
                return Err(crate::Error::param(
                    "samples",
                    "two channels of different types, scales or lengths",
                ))
            }
        })
    }

    /// The largest sample, mm (0 for none).
    pub fn max_mm(&self) -> f32 {
        use rayon::prelude::*;
        (0..self.len())
            .into_par_iter()
            .with_min_len(1 << 16)
            .map(|i| self.fetch(i))
            .reduce(|| 0.0, f32::max)
    }

    /// Little-endian bytes, as stored and uploaded.
    pub fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            SampleData::F32(v) => bytemuck::cast_slice(v).to_vec(),
            SampleData::F16(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            SampleData::U16(v, _) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// From little-endian bytes.
    pub fn from_le_bytes(t: SampleType, bytes: &[u8], scale: f32) -> Self {
        fn decode<const N: usize, T>(bytes: &[u8], from: impl Fn([u8; N]) -> T) -> Vec<T> {
            let word = |c: &[u8]| from(c.try_into().expect("N bytes"));
            bytes.chunks_exact(N).map(word).collect()
        }
        match t {
            SampleType::F32 => SampleData::F32(decode(bytes, f32::from_le_bytes)),
            SampleType::F16 => SampleData::F16(decode(bytes, half::f16::from_le_bytes)),
            SampleType::U16 => SampleData::U16(decode(bytes, u16::from_le_bytes), scale),
        }
    }

    /// Converts baked f32 samples (mm) to `t`; u16 saturates at 65535 steps of `scale`.
    /// Returns the data and the number of saturated samples.
    pub fn quantize(values: &[f32], t: SampleType, scale: f32) -> (Self, usize) {
        match t {
            SampleType::F32 => (SampleData::F32(values.to_vec()), 0),
            SampleType::F16 => {
                let v: Vec<half::f16> = values.iter().map(|x| half::f16::from_f32(*x)).collect();
                let sat = v.iter().filter(|x| x.is_infinite()).count();
                (SampleData::F16(v), sat)
            }
            SampleType::U16 => {
                let mut sat = 0;
                let v = values
                    .iter()
                    .map(|x| {
                        let q = (x / scale).round();
                        if q > 65535.0 {
                            sat += 1;
                        }
                        q.clamp(0.0, 65535.0) as u16
                    })
                    .collect();
                (SampleData::U16(v, scale), sat)
            }
        }
    }
}
