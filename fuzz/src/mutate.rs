//! Seeded mutations: generic byte-level ones (bit flips, interesting integers and floats at any
//! offset, truncations, deletions, insertions, duplications, splices) and the format-aware ones
//! the targets compose from them (a binary header field set to 0 / -1 / huge / NaN, a text
//! `Key = Value` line's number replaced, lines swapped, a JSON node replaced, DICOM tags swapped).

use rand::rngs::SmallRng;
use rand::{Rng, RngCore};

/// The generator every mutation draws from (one per input, seeded from the run's seed and the
/// input's index, so that any input can be replayed alone).
pub type Rand = SmallRng;

/// Interesting integers: boundaries of every width, -1, and sizes that overflow when multiplied.
pub const INTS: [i64; 24] = [
    0,
    1,
    -1,
    2,
    3,
    7,
    127,
    128,
    255,
    256,
    32767,
    32768,
    65535,
    65536,
    0x7fff_ffff,
    -0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    1 << 40,
    1 << 53,
    i64::MAX,
    i64::MIN,
    1 << 62,
    -2,
];

/// Interesting floats: zeros, NaN, infinities, the extremes of f32 and f64, subnormals.
pub const FLOATS: [f64; 16] = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f32::MAX as f64,
    f32::MIN_POSITIVE as f64,
    1e-45,
    1e30,
    1e39,
    1e300,
    f64::MAX,
    5e-324,
    0.5,
];

/// Interesting number spellings for text formats (MetaImage headers, DICOM DS/IS, JSON).
pub const NUMBER_TEXTS: [&str; 30] = [
    "0",
    "-1",
    "1",
    "2",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "1e309",
    "-1e308",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "18446744073709551616",
    "9223372036854775807",
    "-9223372036854775808",
    "2147483647",
    "2147483648",
    "65535",
    "65536",
    "1e-320",
    "-0",
    "1e39",
    "3.5e38",
    "",
    "abc",
    "1 2",
    "100000",
    "0.000001",
];

/// A random element of `xs`.
pub fn pick<'a, T>(rng: &mut Rand, xs: &'a [T]) -> &'a T {
    &xs[rng.random_range(0..xs.len())]
}

/// An interesting integer, or (one in four) a random one.
pub fn int(rng: &mut Rand) -> i64 {
    if rng.random_ratio(1, 4) {
        rng.next_u64() as i64 >> rng.random_range(0..64)
    } else {
        *pick(rng, &INTS)
    }
}

/// An interesting float.
pub fn float(rng: &mut Rand) -> f64 {
    *pick(rng, &FLOATS)
}

/// `v` as `width` bytes (1, 2, 4 or 8), little- or big-endian.
pub fn int_bytes(v: i64, width: usize, big_endian: bool) -> Vec<u8> {
    let le = v.to_le_bytes();
    let mut b = le[..width].to_vec();
    if big_endian {
        b.reverse();
    }
    b
}

/// `v` as f32 (`width` 4) or f64 (8) bytes.
pub fn float_bytes(v: f64, width: usize, big_endian: bool) -> Vec<u8> {
    let mut b = if width == 4 {
        (v as f32).to_le_bytes().to_vec()
    } else {
        v.to_le_bytes().to_vec()
    };
    if big_endian {
        b.reverse();
    }
    b
}

/// Writes `bytes` at `at` (clipped to the buffer).
pub fn put(data: &mut [u8], at: usize, bytes: &[u8]) {
    for (i, b) in bytes.iter().enumerate() {
        if let Some(d) = data.get_mut(at + i) {
            *d = *b;
        }
    }
}

/// One generic byte-level mutation of `data` (kept at most `max_len` bytes long); `splice` is
/// another input to cross over with.
pub fn byte_mutation(rng: &mut Rand, data: &mut Vec<u8>, splice: &[u8], max_len: usize) {
    let len = data.len();
    let at = |rng: &mut Rand| {
        if len == 0 {
            0
        } else {
            rng.random_range(0..len)
        }
    };
    match rng.random_range(0..11) {
        0 | 1 => {
            // bit flips
            for _ in 0..rng.random_range(1..=4) {
                if !data.is_empty() {
                    let i = at(rng);
                    data[i] ^= 1 << rng.random_range(0..8);
                }
            }
        }
        2 => {
            let i = at(rng);
            let v = *pick(rng, &[0u8, 0xff, 0x7f, 0x80, 0x01, b'0', b'\n', b' ', b'=']);
            put(data, i, &[v]);
        }
        3 => {
            let width = *pick(rng, &[1usize, 2, 4, 8]);
            let be = rng.random_bool(0.3);
            let i = at(rng);
            put(data, i, &int_bytes(int(rng), width, be));
        }
        4 => {
            let width = *pick(rng, &[4usize, 8]);
            let be = rng.random_bool(0.3);
            let i = at(rng);
            put(data, i, &float_bytes(float(rng), width, be));
        }
        5 => {
            // truncation: anywhere, or by a few bytes
            if rng.random_bool(0.5) {
                data.truncate(at(rng));
            } else {
                data.truncate(len.saturating_sub(rng.random_range(1..=16)));
            }
        }
        6 => {
            // delete a range
            if len > 0 {
                let i = at(rng);
                let n = rng.random_range(1..=(len - i).min(64));
                data.drain(i..i + n);
            }
        }
        7 => {
            // insert random bytes
            let i = at(rng);
            let n = rng.random_range(1..=32);
            let ins: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            data.splice(i..i, ins);
        }
        8 => {
            // duplicate a range in place
            if len > 0 {
                let i = at(rng);
                let n = rng.random_range(1..=(len - i).min(256));
                let copy = data[i..i + n].to_vec();
                let j = at(rng);
                data.splice(j..j, copy);
            }
        }
        9 => {
            // overwrite a range with a copy of another part
            if len > 1 {
                let i = at(rng);
                let n = rng.random_range(1..=(len - i).min(64));
                let copy = data[i..i + n].to_vec();
                let j = at(rng);
                put(data, j, &copy);
            }
        }
        _ => {
            // splice: head of this input, tail of another
            if !splice.is_empty() {
                let i = at(rng);
                let j = rng.random_range(0..splice.len());
                data.truncate(i);
                data.extend_from_slice(&splice[j..]);
            }
        }
    }
    data.truncate(max_len);
}

/// Replaces the `n`-th run of number-like characters in `text` with an interesting spelling.
pub fn replace_number(rng: &mut Rand, text: &str) -> String {
    let spans = number_spans(text);
    if spans.is_empty() {
        return text.to_string();
    }
    let (a, b) = *pick(rng, &spans);
    let with = if rng.random_ratio(1, 5) {
        int(rng).to_string()
    } else {
        pick(rng, &NUMBER_TEXTS).to_string()
    };
    format!("{}{with}{}", &text[..a], &text[b..])
}

/// Byte spans of the numbers in `text` (digits with sign, dot and exponent).
pub fn number_spans(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_digit() {
            let mut s = i;
            if s > 0 && (b[s - 1] == b'-' || b[s - 1] == b'+') {
                s -= 1;
            }
            let mut e = i;
            while e < b.len() && (b[e].is_ascii_digit() || b"._eE+-".contains(&b[e])) {
                e += 1;
            }
            out.push((s, e));
            i = e;
        } else {
            i += 1;
        }
    }
    out
}

/// One line-level mutation of a text block: swap, delete or duplicate lines, or replace a
/// line's number.
pub fn line_mutation(rng: &mut Rand, text: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    if lines.is_empty() {
        return text.to_string();
    }
    let n = lines.len();
    let i = rng.random_range(0..n);
    match rng.random_range(0..5) {
        0 => {
            let j = rng.random_range(0..n);
            lines.swap(i, j);
        }
        1 => {
            lines.remove(i);
        }
        2 => {
            let l = lines[i].clone();
            lines.insert(rng.random_range(0..=n), l);
        }
        _ => lines[i] = replace_number(rng, &lines[i]),
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out
}

/// An interesting JSON value: numbers of every kind, wrong types, empty containers.
pub fn json_value(rng: &mut Rand) -> serde_json::Value {
    use serde_json::json;
    match rng.random_range(0..10) {
        0 => json!(int(rng)),
        1 => {
            serde_json::Number::from_f64(float(rng)).map_or(json!(null), serde_json::Value::Number)
        }
        2 => json!(u64::MAX),
        3 => json!(null),
        4 => json!(""),
        5 => json!(pick(
            rng,
            &["x", "f32", "npy", "2pp", "raymarch", "lfdrr-lightfield-2"]
        )),
        6 => json!([]),
        7 => json!({}),
        8 => json!(rng.random_bool(0.5)),
        _ => json!([int(rng), int(rng)]),
    }
}

/// Every node of `v` (depth-first), as JSON pointers.
pub fn json_pointers(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
    out.push(at.clone());
    match v {
        serde_json::Value::Object(m) => {
            for (k, x) in m {
                json_pointers(
                    x,
                    format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")),
                    out,
                );
            }
        }
        serde_json::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                json_pointers(x, format!("{at}/{i}"), out);
            }
        }
        _ => {}
    }
}

/// One structural mutation of a JSON document: a node replaced by an interesting value, a number
/// nudged to a boundary, a key removed, an unknown key added, an array shortened or lengthened.
pub fn json_mutation(rng: &mut Rand, doc: &mut serde_json::Value) {
    use serde_json::Value;
    let mut ptrs = Vec::new();
    json_pointers(doc, String::new(), &mut ptrs);
    let p = pick(rng, &ptrs).clone();
    let (parent, key) = match p.rfind('/') {
        Some(i) => (p[..i].to_string(), p[i + 1..].to_string()),
        None => (String::new(), String::new()),
    };
    let choice = rng.random_range(0..6);
    let Some(node) = doc.pointer_mut(&p) else {
        return;
    };
    match choice {
        0 | 1 => *node = json_value(rng),
        2 => {
            if let Value::Number(n) = node {
                let x = n.as_f64().unwrap_or(0.0);
                let v = *pick(
                    rng,
                    &[x * 1e30, -x, x + 1e-9, x * 2.0, 1e300, -1e300, 1e16, 0.0],
                );
                *node = serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number);
            } else {
                *node = json_value(rng);
            }
        }
        3 => match node {
            Value::Array(a) if !a.is_empty() => {
                if rng.random_bool(0.5) {
                    a.pop();
                } else {
                    let last = a[a.len() - 1].clone();
                    for _ in 0..rng.random_range(1..=70) {
                        a.push(last.clone());
                    }
                }
            }
            Value::Object(m) => {
                m.insert("unexpected".into(), json_value(rng));
            }
            _ => *node = json_value(rng),
        },
        _ => {
            // remove the node from its parent
            match doc.pointer_mut(&parent) {
                Some(Value::Object(m)) => {
                    let key = key.replace("~1", "/").replace("~0", "~");
                    m.remove(&key);
                }
                Some(Value::Array(a)) => {
                    if let Ok(i) = key.parse::<usize>() {
                        if i < a.len() {
                            a.remove(i);
                        }
                    }
                }
                _ => {}
            }
        }
    }
}
