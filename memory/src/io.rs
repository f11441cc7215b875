//! Low-level file helpers: atomic writes, fsync, checksums, PNG and raw-float images.

use std::fs::{self, File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use crate::error::{MemoryError, Result, io_err};
use crate::image::{FloatImage, RgbImage};

/// 64-bit checksum (catches torn writes and bit flips, not adversaries): FNV-1a-style mixing of
/// 8-byte little-endian words in 4 independent lanes (fast on megabyte depth maps), then the tail
/// bytes and the length.
pub(crate) fn fnv1a64(bytes: &[u8]) -> u64 {
    const P: u64 = 0x0000_0100_0000_01b3;
    let mut lanes = [
        0xcbf2_9ce4_8422_2325u64,
        0x8422_2325_cbf2_9ce4,
        0x9e37_79b9_7f4a_7c15,
        0x7f4a_7c15_9e37_79b9,
    ];
    let chunks = bytes.chunks_exact(32);
    let tail = chunks.remainder();
    for c in chunks {
        for (k, lane) in lanes.iter_mut().enumerate() {
            let mut w = [0u8; 8];
            w.copy_from_slice(&c[k * 8..k * 8 + 8]);
            *lane = (*lane ^ u64::from_le_bytes(w)).wrapping_mul(P);
            *lane ^= *lane >> 29;
        }
    }
    let mut h =
        lanes[0] ^ lanes[1].rotate_left(17) ^ lanes[2].rotate_left(31) ^ lanes[3].rotate_left(47);
    for &b in tail {
        h = (h ^ u64::from(b)).wrapping_mul(P);
    }
    (h ^ bytes.len() as u64).wrapping_mul(P)
}

/// fsync a folder so that a rename inside it is durable.
pub(crate) fn sync_dir(dir: &Path) -> Result<()> {
    let f = File::open(dir).map_err(io_err(dir))?;
    f.sync_all().map_err(io_err(dir))
}

/// Writes `bytes` to `path` atomically: write `path.tmp`, fsync, rename over `path`, fsync the folder.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8], sync: bool) -> Result<()> {
    let tmp = tmp_path(path);
    {
        let mut f = File::create(&tmp).map_err(io_err(&tmp))?;
        f.write_all(bytes).map_err(io_err(&tmp))?;
        if sync {
            f.sync_all().map_err(io_err(&tmp))?;
        }
    }
    fs::rename(&tmp, path).map_err(io_err(path))?;
    if sync && let Some(parent) = path.parent() {
        sync_dir(parent)?;
    }
    Ok(())
}

fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes a file and fsyncs it (inside a temporary folder that is renamed later).
pub(crate) fn write_synced(path: &Path, bytes: &[u8], sync: bool) -> Result<()> {
    let mut f = File::create(path).map_err(io_err(path))?;
    f.write_all(bytes).map_err(io_err(path))?;
    if sync {
        f.sync_all().map_err(io_err(path))?;
    }
    Ok(())
}

const F32_MAGIC: &[u8; 8] = b"FITF32\0\x01";

/// Raw little-endian `f32` image: 8-byte magic, u32 width, u32 height, values, u64 FNV-1a of values.
pub(crate) fn encode_float_image(img: &FloatImage) -> Vec<u8> {
    let mut out = Vec::with_capacity(16 + img.data.len() * 4 + 8);
    out.extend_from_slice(F32_MAGIC);
    out.extend_from_slice(&img.width.to_le_bytes());
    out.extend_from_slice(&img.height.to_le_bytes());
    for v in &img.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let sum = fnv1a64(&out[16..]);
    out.extend_from_slice(&sum.to_le_bytes());
    out
}

pub(crate) fn read_float_image(path: &Path) -> Result<FloatImage> {
    let bytes = fs::read(path).map_err(io_err(path))?;
    if bytes.len() < 16 {
        return Err(MemoryError::Truncated {
            path: path.into(),
            message: format!("{} bytes, header needs 16", bytes.len()),
        });
    }
    if &bytes[..8] != F32_MAGIC {
        return Err(MemoryError::Format {
            path: path.into(),
            message: "not a raw f32 image (bad magic)".into(),
        });
    }
    let w = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    let h = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]);
    let n = w as usize * h as usize;
    let need = 16 + n * 4 + 8;
    if bytes.len() < need {
        return Err(MemoryError::Truncated {
            path: path.into(),
            message: format!("{} bytes, {w}x{h} image needs {need}", bytes.len()),
        });
    }
    let body = &bytes[16..16 + n * 4];
    let mut sum = [0u8; 8];
    sum.copy_from_slice(&bytes[16 + n * 4..need]);
    if fnv1a64(body) != u64::from_le_bytes(sum) {
        return Err(MemoryError::Format {
            path: path.into(),
            message: "checksum mismatch".into(),
        });
    }
    let data = body
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    FloatImage::new(w, h, data)
}

fn png_err(path: &Path) -> impl FnOnce(String) -> MemoryError + '_ {
    move |message| MemoryError::Png {
        path: path.into(),
        message,
    }
}

pub(crate) fn encode_png_rgb(img: &RgbImage, path: &Path) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(BufWriter::new(&mut out), img.width, img.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        let mut w = enc
            .write_header()
            .map_err(|e| png_err(path)(e.to_string()))?;
        w.write_image_data(&img.data)
            .map_err(|e| png_err(path)(e.to_string()))?;
        w.finish().map_err(|e| png_err(path)(e.to_string()))?;
    }
    Ok(out)
}

fn decode_png(path: &Path) -> Result<(png::OutputInfo, Vec<u8>)> {
    let f = File::open(path).map_err(io_err(path))?;
    let mut dec = png::Decoder::new(BufReader::new(f));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec.read_info().map_err(|e| png_err(path)(e.to_string()))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| png_err(path)("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| png_err(path)(e.to_string()))?;
    buf.truncate(info.buffer_size());
    Ok((info, buf))
}

/// Reads an 8-bit PNG as RGB (gray, gray-alpha and RGBA are converted).
pub fn read_png_rgb(path: &Path) -> Result<RgbImage> {
    let (info, buf) = decode_png(path)?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(png_err(path)(format!(
            "expected 8-bit, got {:?}",
            info.bit_depth
        )));
    }
    let n = info.width as usize * info.height as usize;
    let data = match info.color_type {
        png::ColorType::Rgb => buf,
        png::ColorType::Rgba => buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        png::ColorType::Indexed => return Err(png_err(path)("palette not expanded".into())),
    };
    if data.len() != n * 3 {
        return Err(MemoryError::Truncated {
            path: path.into(),
            message: "PNG pixel data short".into(),
        });
    }
    RgbImage::new(info.width, info.height, data)
}

/// Reads a 16-bit single-channel depth PNG and scales it to metres (`value * scale`; 0 -> NaN).
pub fn read_png_depth(path: &Path, metres_per_unit: f32) -> Result<FloatImage> {
    let (info, buf) = decode_png(path)?;
    if info.bit_depth != png::BitDepth::Sixteen || info.color_type != png::ColorType::Grayscale {
        return Err(png_err(path)(format!(
            "expected 16-bit gray, got {:?} {:?}",
            info.bit_depth, info.color_type
        )));
    }
    let data = buf
        .chunks_exact(2)
        .map(|c| {
            let v = u16::from_be_bytes([c[0], c[1]]);
            if v == 0 {
                f32::NAN
            } else {
                f32::from(v) * metres_per_unit
            }
        })
        .collect();
    FloatImage::new(info.width, info.height, data)
}

/// Opens `path` for appending (creating it).
pub(crate) fn open_append(path: &Path) -> Result<File> {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(io_err(path))
}

/// Reads a whole file.
pub(crate) fn read_all(path: &Path) -> Result<Vec<u8>> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let mut v = Vec::new();
    f.read_to_end(&mut v).map_err(io_err(path))?;
    Ok(v)
}
