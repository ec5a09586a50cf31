//! One camera frame as sent to the VLM: its bytes and their media type.

use base64::Engine;
use base64::alphabet;
use base64::engine::DecodePaddingMode;
use base64::engine::general_purpose::{GeneralPurpose, GeneralPurposeConfig, STANDARD};
use sha2::{Digest, Sha256};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ImageError {
    #[error("image is empty")]
    Empty,
    #[error("image is not valid base64: {0}")]
    InvalidBase64(String),
    #[error("data URI is not base64-encoded (expected \"data:<type>;base64,<data>\")")]
    NotBase64DataUri,
    #[error("image format not recognised (expected JPEG, PNG or WebP)")]
    UnknownFormat,
}

/// An image with a media type the VLM servers accept (JPEG, PNG or WebP).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageInput {
    pub bytes: Vec<u8>,
    /// `image/jpeg`, `image/png` or `image/webp`.
    pub mime: String,
}

impl ImageInput {
    /// An image from raw bytes, its type taken from the bytes themselves: clients mislabel
    /// uploads, and the VLM server decodes by content anyway.
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Self, ImageError> {
        if bytes.is_empty() {
            return Err(ImageError::Empty);
        }
        let mime = sniff_mime(&bytes).ok_or(ImageError::UnknownFormat)?;
        Ok(Self {
            bytes,
            mime: mime.to_string(),
        })
    }

    /// An image from base64 text as clients send it in JSON: raw base64 (standard or
    /// URL-safe alphabet, padding optional, line breaks allowed) or a
    /// `data:image/...;base64,` URI. The declared type of a data URI is ignored in favour of
    /// the magic bytes.
    pub fn from_base64(text: &str) -> Result<Self, ImageError> {
        let text = text.trim();
        let payload = match text.strip_prefix("data:") {
            Some(rest) => {
                let (header, data) = rest.split_once(',').ok_or(ImageError::NotBase64DataUri)?;
                if !header
                    .rsplit(';')
                    .next()
                    .is_some_and(|p| p.eq_ignore_ascii_case("base64"))
                {
                    return Err(ImageError::NotBase64DataUri);
                }
                data
            }
            None => text,
        };
        let compact: String = payload
            .chars()
            .filter(|c| !c.is_ascii_whitespace())
            .collect();
        if compact.is_empty() {
            return Err(ImageError::Empty);
        }
        let bytes = lenient(&alphabet::STANDARD)
            .decode(&compact)
            .or_else(|first| {
                lenient(&alphabet::URL_SAFE)
                    .decode(&compact)
                    .map_err(|_| first)
            })
            .map_err(|e| ImageError::InvalidBase64(e.to_string()))?;
        Self::from_bytes(bytes)
    }

    /// `data:<mime>;base64,<bytes>`, the form an `image_url` content part carries.
    pub fn data_uri(&self) -> String {
        format!("data:{};base64,{}", self.mime, STANDARD.encode(&self.bytes))
    }

    /// Lower-case hex SHA-256 of the bytes: the image part of a caption cache key.
    pub fn sha256_hex(&self) -> String {
        hex(&Sha256::digest(&self.bytes))
    }
}

/// JPEG, PNG or WebP by magic bytes.
pub fn sniff_mime(bytes: &[u8]) -> Option<&'static str> {
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Some("image/jpeg")
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        Some("image/png")
    } else if bytes.len() >= 12 && &bytes[..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        Some("image/webp")
    } else {
        None
    }
}

/// Lower-case hex of `bytes`.
pub(crate) fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(bytes.len() * 2), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

fn lenient(alphabet: &alphabet::Alphabet) -> GeneralPurpose {
    GeneralPurpose::new(
        alphabet,
        GeneralPurposeConfig::new().with_decode_padding_mode(DecodePaddingMode::Indifferent),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::engine::general_purpose::{STANDARD_NO_PAD, URL_SAFE_NO_PAD};

    const JPEG: &[u8] = &[
        0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, b'J', b'F', b'I', b'F', 0xFB,
    ];
    const PNG: &[u8] = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR";
    const WEBP: &[u8] = b"RIFF\x24\0\0\0WEBPVP8 ";

    #[test]
    fn sniffs_the_three_formats() {
        assert_eq!(sniff_mime(JPEG), Some("image/jpeg"));
        assert_eq!(sniff_mime(PNG), Some("image/png"));
        assert_eq!(sniff_mime(WEBP), Some("image/webp"));
        assert_eq!(sniff_mime(b"GIF89a"), None);
        assert_eq!(sniff_mime(b"RIFF"), None);
    }

    #[test]
    fn decodes_raw_base64_and_data_uris() {
        let raw = STANDARD.encode(JPEG);
        let image = ImageInput::from_base64(&raw).expect("raw base64");
        assert_eq!(
            (image.bytes.as_slice(), image.mime.as_str()),
            (JPEG, "image/jpeg")
        );
        assert_eq!(image.data_uri(), format!("data:image/jpeg;base64,{raw}"));

        // The declared type loses to the bytes.
        let uri = format!("data:image/jpeg;base64,{}", STANDARD.encode(PNG));
        assert_eq!(
            ImageInput::from_base64(&uri).expect("uri").mime,
            "image/png"
        );

        let wrapped = STANDARD.encode(WEBP);
        let wrapped = format!("  {}\n{}\n", &wrapped[..8], &wrapped[8..]);
        assert_eq!(
            ImageInput::from_base64(&wrapped).expect("line breaks").mime,
            "image/webp"
        );
        assert!(ImageInput::from_base64(&STANDARD_NO_PAD.encode(JPEG)).is_ok());
        assert!(ImageInput::from_base64(&URL_SAFE_NO_PAD.encode(JPEG)).is_ok());
    }

    #[test]
    fn refuses_bad_input() {
        assert!(matches!(
            ImageInput::from_base64("not base64 at all!"),
            Err(ImageError::InvalidBase64(_))
        ));
        assert_eq!(
            ImageInput::from_base64(&STANDARD.encode(b"GIF89a....")),
            Err(ImageError::UnknownFormat)
        );
        assert_eq!(
            ImageInput::from_base64("data:image/png,%89PNG"),
            Err(ImageError::NotBase64DataUri)
        );
        assert_eq!(
            ImageInput::from_base64("data:image/png;base64"),
            Err(ImageError::NotBase64DataUri)
        );
        assert_eq!(ImageInput::from_base64("  "), Err(ImageError::Empty));
        assert_eq!(ImageInput::from_bytes(Vec::new()), Err(ImageError::Empty));
    }

    #[test]
    fn hashes_are_lower_hex_sha256() {
        let image = ImageInput::from_bytes(JPEG.to_vec()).expect("jpeg");
        let hash = image.sha256_hex();
        assert_eq!(hash.len(), 64);
        assert!(
            hash.chars()
                .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
        );
        assert_eq!(
            hex(&Sha256::digest(b"abc")),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
