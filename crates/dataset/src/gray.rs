//! Images to 8-bit grey, the one form the tracker works on, from a
//! file's bytes (PNG, JPEG, BMP) or from raw colour: the same conversion
//! whichever way an image comes (a EuRoC file, a ROS 2 message), so that
//! the same picture gives the same pixels.
//!
//! The decoders are Rust crates (`zune-jpeg` for JPEG, `png` for PNG,
//! `image` for BMP and as the second try on what those two refuse), not
//! OpenCV's `imgcodecs`:
//! that module links GDAL and with it over a hundred shared libraries,
//! loaded at every start of every isfm command (the cost is in
//! `docs/experiments.md`, "imgcodecs at start-up"), and which a vehicle
//! would otherwise have to carry. Conversions follow OpenCV's
//! `IMREAD_GRAYSCALE`: 16-bit grey keeps its high byte, colour is
//! [`luma_bt601`], except a colour JPEG, whose grey is its own luma
//! channel (libjpeg's grey output, which `IMREAD_GRAYSCALE` asks for).

/// 8-bit grey from red, green and blue with ITU-R BT.601's weights,
/// rounded, as OpenCV's `cvtColor` and `IMREAD_GRAYSCALE` give it.
pub fn luma_bt601(r: u8, g: u8, b: u8) -> u8 {
    (0.299 * f64::from(r) + 0.587 * f64::from(g) + 0.114 * f64::from(b)).round() as u8
}

/// Decodes a PNG, JPEG or BMP file's bytes (told by their content) to
/// 8-bit grey, row-major: width, height, pixels. What is not a decodable
/// image is an error with the reason.
pub fn decode_gray_bytes(bytes: &[u8]) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    if is_jpeg(bytes) {
        if let Some(decoded) = decode_jpeg_luma(bytes) {
            return Ok(decoded);
        }
    }
    if is_png(bytes) {
        if let Some(decoded) = decode_png_gray(bytes) {
            return Ok(decoded);
        }
    }
    decode_gray_other(bytes)
}

/// A PNG as 8-bit grey by the `png` crate: palettes and bit depths under
/// 8 expanded, 16 bits to their high byte, colour by [`luma_bt601`],
/// alpha dropped. `None` when it cannot decode the file, so the caller
/// can try the `image` crate's decoder, which names the reason.
fn decode_png_gray(bytes: &[u8]) -> Option<(u32, u32, Vec<u8>)> {
    use png::{BitDepth, ColorType, Transformations};
    let limits = png::Limits {
        bytes: 4 * MAX_SIDE_PX * MAX_SIDE_PX,
    };
    let mut dec = png::Decoder::new_with_limits(std::io::Cursor::new(bytes), limits);
    dec.set_transformations(Transformations::EXPAND);
    let mut reader = dec.read_info().ok()?;
    let (w, h) = (reader.info().width, reader.info().height);
    if w as usize > MAX_SIDE_PX || h as usize > MAX_SIDE_PX {
        return None;
    }
    let mut buf = vec![0u8; reader.output_buffer_size()?];
    let out = reader.next_frame(&mut buf).ok()?;
    let (colour, depth) = (out.color_type, out.bit_depth);
    let sample_bytes = match depth {
        BitDepth::Eight => 1,
        BitDepth::Sixteen => 2,
        _ => return None,
    };
    let channels = match colour {
        ColorType::Grayscale => 1,
        ColorType::GrayscaleAlpha => 2,
        ColorType::Rgb => 3,
        ColorType::Rgba => 4,
        ColorType::Indexed => return None,
    };
    let (width, height) = (out.width as usize, out.height as usize);
    let pixel = channels * sample_bytes;
    if pixel == 1 && out.line_size == width {
        // 8-bit grey, the common camera case: the buffer is the image.
        buf.truncate(width * height);
        return (buf.len() == width * height).then_some((out.width, out.height, buf));
    }
    let mut px = Vec::with_capacity(width * height);
    for row in buf.chunks_exact(out.line_size).take(height) {
        // Big-endian samples: a 16-bit one's high byte comes first.
        for p in row[..width * pixel].chunks_exact(pixel) {
            px.push(if channels >= 3 {
                luma_bt601(p[0], p[sample_bytes], p[2 * sample_bytes])
            } else {
                p[0]
            });
        }
    }
    (px.len() == width * height).then_some((out.width, out.height, px))
}

/// A JPEG is told by its start-of-image marker and the marker after it.
fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xff, 0xd8, 0xff])
}

/// A PNG is told by its eight-byte signature.
fn is_png(bytes: &[u8]) -> bool {
    bytes.starts_with(b"\x89PNG\r\n\x1a\n")
}

/// Images larger than this on a side are refused before any pixel is
/// allocated: a damaged header can claim 65535 × 65535. Cameras a
/// tracker runs on are far below it (8192² grey is 64 MiB).
const MAX_SIDE_PX: usize = 8_192;

/// A JPEG's luma as 8-bit grey, by `zune-jpeg`; `None` when it cannot
/// decode the file (a coding it does not support, damage), so the caller
/// can try the `image` crate's decoder, which names the reason.
fn decode_jpeg_luma(bytes: &[u8]) -> Option<(u32, u32, Vec<u8>)> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::Luma)
        .set_max_width(MAX_SIDE_PX)
        .set_max_height(MAX_SIDE_PX);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(bytes, options);
    let px = dec.decode().ok()?;
    let (w, h) = dec.dimensions()?;
    (px.len() == w * h).then_some((u32::try_from(w).ok()?, u32::try_from(h).ok()?, px))
}

/// [`decode_gray_bytes`] by the `image` crate's decoders.
fn decode_gray_other(bytes: &[u8]) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    use image::DynamicImage;
    let decoded = image::io::Reader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .decode()
        .map_err(|e| format!("not a decodable image: {e}"))?;
    let (w, h) = (decoded.width(), decoded.height());
    let pixels = match decoded {
        DynamicImage::ImageLuma8(img) => img.into_raw(),
        DynamicImage::ImageLuma16(img) => img.into_raw().iter().map(|&v| (v >> 8) as u8).collect(),
        DynamicImage::ImageRgb8(img) => {
            img.pixels().map(|p| luma_bt601(p[0], p[1], p[2])).collect()
        }
        DynamicImage::ImageRgba8(img) => {
            img.pixels().map(|p| luma_bt601(p[0], p[1], p[2])).collect()
        }
        other => {
            let rgb = other.to_rgb8();
            rgb.pixels().map(|p| luma_bt601(p[0], p[1], p[2])).collect()
        }
    };
    Ok((w, h, pixels))
}

/// Decodes a file's bytes to 8-bit grey at 1/`factor` of its size
/// (`factor` 1, 2, 4 or 8; width and height rounded up), as
/// [`decode_gray_bytes`] does at full size: each pixel the rounded mean
/// of its block of the full decode ([`reduce`]), the average a tracker
/// working at that size would compute anyway.
pub fn decode_gray_scaled_bytes(
    bytes: &[u8],
    factor: u32,
) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    if !matches!(factor, 1 | 2 | 4 | 8) {
        return Err(format!("reduction factor {factor} is not 1, 2, 4 or 8"));
    }
    let (w, h, px) = decode_gray_bytes(bytes)?;
    reduce(w, h, px, factor)
}

/// An 8-bit grey image (`w × h` pixels, row-major) at 1/`factor` of its
/// size, each pixel the rounded mean of its `factor × factor` block
/// (blocks at the right and bottom edges cut short).
pub fn reduce(
    w: u32,
    h: u32,
    px: Vec<u8>,
    factor: u32,
) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    if !matches!(factor, 1 | 2 | 4 | 8) {
        return Err(format!("reduction factor {factor} is not 1, 2, 4 or 8"));
    }
    if px.len() as u64 != u64::from(w) * u64::from(h) {
        return Err(format!("{} pixels for {w} × {h}", px.len()));
    }
    if factor == 1 {
        return Ok((w, h, px));
    }
    let (rw, rh) = (w.div_ceil(factor), h.div_ceil(factor));
    let mut out = vec![0u8; rw as usize * rh as usize];
    if factor == 2 && w.is_multiple_of(2) && h.is_multiple_of(2) {
        halve_even(w as usize, &px, &mut out);
        return Ok((rw, rh, out));
    }
    for y in 0..rh {
        for x in 0..rw {
            let (mut sum, mut n) = (0u32, 0u32);
            for yy in y * factor..((y + 1) * factor).min(h) {
                for xx in x * factor..((x + 1) * factor).min(w) {
                    sum += u32::from(px[(yy * w + xx) as usize]);
                    n += 1;
                }
            }
            out[(y * rw + x) as usize] = ((sum + n / 2) / n.max(1)) as u8;
        }
    }
    Ok((rw, rh, out))
}

/// [`reduce`] by 2 of an image of even width `w` and even height: the
/// case of every camera the tracker halves, written so the compiler can
/// vectorise it (the general loop costs more than the tracking it feeds).
fn halve_even(w: usize, px: &[u8], out: &mut [u8]) {
    let rw = w / 2;
    for (o, rows) in out.chunks_exact_mut(rw).zip(px.chunks_exact(2 * w)) {
        let (a, b) = rows.split_at(w);
        for (x, q) in o.iter_mut().enumerate() {
            let s = u16::from(a[2 * x])
                + u16::from(a[2 * x + 1])
                + u16::from(b[2 * x])
                + u16::from(b[2 * x + 1]);
            *q = ((s + 2) >> 2) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg_of(img: image::DynamicImage) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageOutputFormat::Jpeg(95))
            .expect("encode");
        out.into_inner()
    }

    #[test]
    fn a_jpeg_decodes_to_the_grey_the_image_crate_gives() {
        let grey = image::GrayImage::from_fn(64, 40, |x, y| image::Luma([(3 * x + 2 * y) as u8]));
        let bytes = jpeg_of(image::DynamicImage::ImageLuma8(grey.clone()));
        let (w, h, px) = decode_gray_bytes(&bytes).expect("decodes");
        assert_eq!((w, h), (64, 40));
        let other = decode_gray_other(&bytes).expect("decodes").2;
        // Two decoders of one file: their IDCTs may round differently.
        let worst = px.iter().zip(&other).map(|(a, b)| a.abs_diff(*b)).max();
        assert!(worst <= Some(1), "worst difference {worst:?}");
        // A colour JPEG gives its luma channel: BT.601 of its colours,
        // up to the chroma's rounding.
        let rgb = image::RgbImage::from_fn(32, 16, |x, y| {
            image::Rgb([(8 * x) as u8, 90, (10 * y) as u8])
        });
        let bytes = jpeg_of(image::DynamicImage::ImageRgb8(rgb));
        let (w, h, px) = decode_gray_bytes(&bytes).expect("decodes");
        assert_eq!((w, h), (32, 16));
        let other = decode_gray_other(&bytes).expect("decodes").2;
        let worst = px.iter().zip(&other).map(|(a, b)| a.abs_diff(*b)).max();
        assert!(worst <= Some(3), "worst difference {worst:?}");
    }

    #[test]
    fn a_damaged_jpeg_is_an_error_or_an_image_of_its_size_never_a_panic() {
        let grey = image::GrayImage::from_fn(48, 32, |x, y| image::Luma([(x ^ y) as u8]));
        let bytes = jpeg_of(image::DynamicImage::ImageLuma8(grey));
        for cut in [3, 20, bytes.len() / 2, bytes.len() - 2] {
            if let Ok((w, h, px)) = decode_gray_bytes(&bytes[..cut]) {
                assert_eq!(px.len(), w as usize * h as usize);
            }
        }
        let mut damaged = bytes.clone();
        let mid = damaged.len() / 2;
        damaged[mid..mid + 16].fill(0xff);
        if let Ok((w, h, px)) = decode_gray_bytes(&damaged) {
            assert_eq!(px.len(), w as usize * h as usize);
        }
        // A header claiming a huge image is refused, not allocated.
        assert!(
            decode_gray_bytes(b"\xff\xd8\xff\xc0\x00\x0b\x08\xff\xff\xff\xff\x01\x01\x11\x00")
                .is_err()
        );
    }

    fn png_of(
        w: u32,
        h: u32,
        colour: png::ColorType,
        depth: png::BitDepth,
        data: &[u8],
    ) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, w, h);
            enc.set_color(colour);
            enc.set_depth(depth);
            if colour == png::ColorType::Indexed {
                enc.set_palette(vec![0, 0, 0, 200, 100, 50, 10, 250, 30, 255, 255, 255]);
            }
            let mut writer = enc.write_header().expect("header");
            writer.write_image_data(data).expect("data");
        }
        out
    }

    #[test]
    fn every_kind_of_png_decodes_to_the_grey_the_image_crate_gives() {
        use png::{BitDepth, ColorType};
        let (w, h) = (9u32, 5u32);
        let n = (w * h) as usize;
        let ramp = |k: usize| {
            (0..n * k)
                .map(|i| (i * 53 % 256) as u8)
                .collect::<Vec<u8>>()
        };
        let cases = [
            (ColorType::Grayscale, BitDepth::Eight, ramp(1)),
            (ColorType::Grayscale, BitDepth::Sixteen, ramp(2)),
            (ColorType::GrayscaleAlpha, BitDepth::Eight, ramp(2)),
            (ColorType::Rgb, BitDepth::Eight, ramp(3)),
            (ColorType::Rgba, BitDepth::Eight, ramp(4)),
            (ColorType::Rgb, BitDepth::Sixteen, ramp(6)),
            (
                ColorType::Indexed,
                BitDepth::Eight,
                (0..n).map(|i| (i % 4) as u8).collect(),
            ),
        ];
        for (colour, depth, data) in cases {
            let bytes = png_of(w, h, colour, depth, &data);
            let ours = decode_gray_bytes(&bytes).expect("decodes");
            let theirs = decode_gray_other(&bytes).expect("decodes");
            assert_eq!((ours.0, ours.1), (w, h), "{colour:?} {depth:?}");
            // 16-bit colour: the high byte here, the image crate rounds.
            let worst = ours
                .2
                .iter()
                .zip(&theirs.2)
                .map(|(a, b)| a.abs_diff(*b))
                .max();
            assert!(
                worst <= Some(1),
                "{colour:?} {depth:?}: worst difference {worst:?}"
            );
        }
        // A damaged PNG is an error, not a panic.
        let mut bytes = png_of(w, h, ColorType::Grayscale, BitDepth::Eight, &ramp(1));
        let mid = bytes.len() / 2;
        bytes[mid..mid + 8].fill(0xff);
        assert!(decode_gray_bytes(&bytes).is_err());
    }

    #[test]
    fn halving_an_even_image_is_the_general_block_mean() {
        let (w, h) = (38u32, 22u32);
        let px: Vec<u8> = (0..w * h).map(|i| (i * 37 % 251) as u8).collect();
        let (rw, rh, fast) = reduce(w, h, px.clone(), 2).expect("reduces");
        assert_eq!((rw, rh), (19, 11));
        for y in 0..rh as usize {
            for x in 0..rw as usize {
                let at = |xx: usize, yy: usize| u32::from(px[yy * w as usize + xx]);
                let s = at(2 * x, 2 * y)
                    + at(2 * x + 1, 2 * y)
                    + at(2 * x, 2 * y + 1)
                    + at(2 * x + 1, 2 * y + 1);
                assert_eq!(
                    u32::from(fast[y * rw as usize + x]),
                    (s + 2) / 4,
                    "({x}, {y})"
                );
            }
        }
        // An odd size goes the general way, its last column a mean of two.
        let (rw, _, odd) = reduce(3, 2, vec![10, 20, 30, 40, 50, 61], 2).expect("reduces");
        assert_eq!((rw, odd), (2, vec![30, 46]));
    }
}
