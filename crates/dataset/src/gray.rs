//! Images to 8-bit grey, the one form the tracker works on, from a
//! file's bytes (PNG, JPEG, BMP) or from raw colour: the same conversion
//! whichever way an image comes (a EuRoC file, a ROS 2 message), so that
//! the same picture gives the same pixels.
//!
//! The decoders are the Rust `image` crate's, not OpenCV's `imgcodecs`:
//! that module links GDAL and with it over a hundred shared libraries,
//! loaded at every start of every isfm command (the cost is in
//! `docs/experiments.md`, "imgcodecs at start-up"), and which a vehicle
//! would otherwise have to carry. Conversions follow OpenCV's
//! `IMREAD_GRAYSCALE`: 16-bit grey keeps its high byte, colour is
//! [`luma_bt601`].

/// 8-bit grey from red, green and blue with ITU-R BT.601's weights,
/// rounded, as OpenCV's `cvtColor` and `IMREAD_GRAYSCALE` give it.
pub fn luma_bt601(r: u8, g: u8, b: u8) -> u8 {
    (0.299 * f64::from(r) + 0.587 * f64::from(g) + 0.114 * f64::from(b)).round() as u8
}

/// Decodes a PNG, JPEG or BMP file's bytes (told by their content) to
/// 8-bit grey, row-major: width, height, pixels. What is not a decodable
/// image is an error with the reason.
pub fn decode_gray_bytes(bytes: &[u8]) -> std::result::Result<(u32, u32, Vec<u8>), String> {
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
/// [`decode_gray_bytes`] does at full size. A JPEG is decoded straight at
/// the reduced size (DCT scaling), which costs a fraction of a full decode
/// and gives the block average a tracker working at that size would
/// compute anyway; other formats are decoded whole and averaged over
/// `factor × factor` blocks ([`reduce`]).
pub fn decode_gray_scaled_bytes(
    bytes: &[u8],
    factor: u32,
) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    use image::codecs::jpeg::JpegDecoder;
    use image::ImageDecoder as _;
    if !matches!(factor, 1 | 2 | 4 | 8) {
        return Err(format!("reduction factor {factor} is not 1, 2, 4 or 8"));
    }
    let is_jpeg = bytes.starts_with(&[0xff, 0xd8, 0xff]);
    if is_jpeg {
        let mut dec = JpegDecoder::new(std::io::Cursor::new(bytes))
            .map_err(|e| format!("not a decodable image: {e}"))?;
        let (w, h) = dec.dimensions();
        if factor > 1 {
            let (rw, rh) = (w.div_ceil(factor), h.div_ceil(factor));
            let (Ok(rw16), Ok(rh16)) = (u16::try_from(rw), u16::try_from(rh)) else {
                return Err("too large".into());
            };
            dec.scale(rw16, rh16)
                .map_err(|e| format!("not a decodable image: {e}"))?;
        }
        if dec.color_type() == image::ColorType::L8 {
            let (w, h) = dec.dimensions();
            let mut px = vec![0u8; w as usize * h as usize];
            dec.read_image(&mut px)
                .map_err(|e| format!("not a decodable image: {e}"))?;
            return Ok((w, h, px));
        }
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
