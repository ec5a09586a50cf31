//! Stable 64-bit feature keys.
//!
//! Keys are persisted (SQLite), so they must not depend on the process, the platform or
//! the Rust version: `std`'s `DefaultHasher` is out. We use **FNV-1a 64-bit** (offset basis
//! `0xcbf29ce484222325`, prime `0x100000001b3`) over this byte layout:
//!
//! - labelled `(label_u, label_v, d)`: `b'L'`, `len(label_u)` as u32 LE, the UTF-8 bytes of
//!   `label_u`, `len(label_v)` as u32 LE, the bytes of `label_v`, `d` as u32 LE;
//! - unlabelled `d`: `b'U'`, `d` as u32 LE.
//!
//! The length prefixes make the encoding injective; the tag byte keeps the two kinds apart.
//! With a few thousand distinct features, a 64-bit collision has probability ~1e-12.

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

#[derive(Clone, Copy)]
struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Self(FNV_OFFSET)
    }

    fn write(mut self, bytes: &[u8]) -> Self {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
        self
    }

    fn write_u32(self, x: u32) -> Self {
        self.write(&x.to_le_bytes())
    }

    fn write_str(self, s: &str) -> Self {
        // Labels longer than 4 GiB do not occur; saturate rather than panic.
        let len = u32::try_from(s.len()).unwrap_or(u32::MAX);
        self.write_u32(len).write(s.as_bytes())
    }
}

/// Key of the labelled feature `(label_u, label_v, d)`.
pub fn labelled_key(label_u: &str, label_v: &str, d: u32) -> u64 {
    Fnv1a::new()
        .write(b"L")
        .write_str(label_u)
        .write_str(label_v)
        .write_u32(d)
        .0
}

/// Key of the unlabelled feature `d`.
pub fn unlabelled_key(d: u32) -> u64 {
    Fnv1a::new().write(b"U").write_u32(d).0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_published_vectors() {
        assert_eq!(Fnv1a::new().0, 0xcbf29ce484222325);
        assert_eq!(Fnv1a::new().write(b"a").0, 0xaf63dc4c8601ec8c);
        assert_eq!(Fnv1a::new().write(b"foobar").0, 0x85944171f73967e8);
    }

    #[test]
    fn keys_are_pinned() {
        // Persisted keys: these values must never change (computed independently in Python).
        assert_eq!(labelled_key("tree", "sign", 1), PINNED_TREE_SIGN_1);
        assert_eq!(unlabelled_key(2), PINNED_U2);
    }

    #[test]
    fn encoding_is_unambiguous() {
        assert_ne!(labelled_key("ab", "c", 1), labelled_key("a", "bc", 1));
        assert_ne!(labelled_key("a", "b", 1), labelled_key("b", "a", 1));
        assert_ne!(labelled_key("a", "b", 1), labelled_key("a", "b", 2));
    }

    const PINNED_TREE_SIGN_1: u64 = 0x7177_9897_3147_a6e3;
    const PINNED_U2: u64 = 0xdbee_355c_87db_8d72;
}
