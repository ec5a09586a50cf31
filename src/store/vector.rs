//! f32 vectors as little-endian BLOBs: compact, bit-exact, and independent of the host's
//! byte order.

use super::StoreError;

/// Encodes a vector as `4·len` little-endian bytes.
pub fn encode(vector: &[f32]) -> Vec<u8> {
    vector.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Decodes a BLOB written by [`encode`]. A length that is not a multiple of 4 cannot come
/// from `encode`, so it is reported as corruption (naming `what`) rather than truncated.
pub fn decode(bytes: &[u8], what: impl FnOnce() -> String) -> Result<Vec<f32>, StoreError> {
    if !bytes.len().is_multiple_of(4) {
        return Err(StoreError::corrupt(format!(
            "{}: vector BLOB of {} bytes is not a whole number of f32",
            what(),
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_bit_exact() {
        let v = [0.0, -0.0, 1.5, f32::MIN_POSITIVE, f32::MAX, f32::NAN, 1e-40];
        let back = decode(&encode(&v), || "v".into()).unwrap();
        let bits = |xs: &[f32]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&v));
    }

    #[test]
    fn little_endian_layout() {
        assert_eq!(encode(&[1.0]), vec![0x00, 0x00, 0x80, 0x3f]);
    }

    #[test]
    fn empty_is_empty() {
        assert!(decode(&[], || "v".into()).unwrap().is_empty());
    }

    #[test]
    fn bad_length_is_corrupt() {
        let err = decode(&[1, 2, 3, 4, 5], || "embedding 7".into()).unwrap_err();
        assert!(matches!(err, StoreError::Corrupt { ref what } if what.contains("embedding 7")));
    }
}
