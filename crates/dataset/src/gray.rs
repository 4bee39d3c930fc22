//! Images to 8-bit grey, the one form the tracker works on, from a
//! file's bytes (PNG, JPEG, BMP) or from raw colour: the same conversion
//! whichever way an image comes (a EuRoC file, a ROS 2 message), so that
//! the same picture gives the same pixels.
//!
//! The decoders are Rust crates (`zune-jpeg` for JPEG, `image` for PNG
//! and BMP and as a second try on a JPEG), not OpenCV's `imgcodecs`:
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
    decode_gray_other(bytes)
}

/// A JPEG is told by its start-of-image marker and the marker after it.
fn is_jpeg(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0xff, 0xd8, 0xff])
}

/// Images larger than this on a side are refused before any pixel is
/// allocated: a damaged header can claim 65535 × 65535.
const MAX_SIDE_PX: usize = 16_384;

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
