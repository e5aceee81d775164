//! TensorBoard event files (scalars only), written directly: TFRecord framing with masked
//! CRC-32C around hand-encoded `Event` protobufs, so no TensorFlow is needed.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::Path;

/// Append-only writer of `events.out.tfevents.*`.
pub struct EventWriter {
    out: BufWriter<File>,
}

impl EventWriter {
    /// A new event file in `dir` (TensorBoard reads every event file of a directory).
    pub fn create(dir: &Path) -> std::io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "localhost".into());
        let name = format!(
            "events.out.tfevents.{}.{}.{}",
            now.as_secs(),
            host,
            std::process::id()
        );
        let f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(dir.join(name))?;
        let mut w = EventWriter {
            out: BufWriter::new(f),
        };
        // First event: file_version (field 3).
        let mut ev = Vec::new();
        put_double(&mut ev, 1, now.as_secs_f64());
        put_bytes(&mut ev, 3, b"brain.Event:2");
        w.record(&ev)?;
        Ok(w)
    }

    /// One scalar under `tag` (e.g. `charts/episodic_return`) at `step`.
    pub fn scalar(&mut self, tag: &str, step: i64, value: f32) -> std::io::Result<()> {
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let mut val = Vec::new();
        put_bytes(&mut val, 1, tag.as_bytes());
        val.push((2 << 3) | 5); // simple_value: float, wire type 5
        val.extend_from_slice(&value.to_le_bytes());
        let mut summary = Vec::new();
        put_bytes(&mut summary, 1, &val);
        let mut ev = Vec::new();
        put_double(&mut ev, 1, wall.as_secs_f64());
        put_varint_field(&mut ev, 2, step as u64);
        put_bytes(&mut ev, 5, &summary);
        self.record(&ev)
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(data)?;
        self.out.write_all(&masked_crc(data).to_le_bytes())
    }
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_varint_field(out: &mut Vec<u8>, field: u32, v: u64) {
    put_varint(out, (field as u64) << 3);
    put_varint(out, v);
}

fn put_double(out: &mut Vec<u8>, field: u32, v: f64) {
    put_varint(out, ((field as u64) << 3) | 1);
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_bytes(out: &mut Vec<u8>, field: u32, b: &[u8]) {
    put_varint(out, ((field as u64) << 3) | 2);
    put_varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

/// CRC-32C (Castagnoli), bitwise.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// TFRecord's masked CRC.
fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        // The standard check value of CRC-32C: crc32c(b"123456789") = 0xE3069283.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn writes_framed_records() {
        let dir = std::env::temp_dir().join(format!("tb-test-{}", std::process::id()));
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalar("charts/x", 3, 1.5).unwrap();
        w.flush().unwrap();
        let f = std::fs::read_dir(&dir)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let b = std::fs::read(f).unwrap();
        // Walk the records: each is len(8) crc(4) data crc(4), and both CRCs verify.
        let mut i = 0;
        let mut n = 0;
        while i < b.len() {
            let len = u64::from_le_bytes(b[i..i + 8].try_into().unwrap()) as usize;
            assert_eq!(
                u32::from_le_bytes(b[i + 8..i + 12].try_into().unwrap()),
                masked_crc(&b[i..i + 8])
            );
            let data = &b[i + 12..i + 12 + len];
            assert_eq!(
                u32::from_le_bytes(b[i + 12 + len..i + 16 + len].try_into().unwrap()),
                masked_crc(data)
            );
            i += 16 + len;
            n += 1;
        }
        assert_eq!(n, 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
