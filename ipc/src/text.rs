//! Fixed-capacity UTF-8 text for messages.

use iceoryx2::prelude::ZeroCopySend;

/// UTF-8 text of at most `N` bytes, NUL-padded, in a fixed array (so it can live in shared
/// memory). A peer reads it as the bytes up to the first NUL, or all `N`.
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct FixedText<const N: usize> {
    bytes: [u8; N],
}

impl<const N: usize> FixedText<N> {
    /// Empty text.
    pub const fn empty() -> Self {
        Self { bytes: [0; N] }
    }

    /// `text`, or `None` when it is longer than `N` bytes or holds a NUL.
    pub fn new(text: &str) -> Option<Self> {
        if text.len() > N || text.as_bytes().contains(&0) {
            return None;
        }
        let mut bytes = [0; N];
        bytes[..text.len()].copy_from_slice(text.as_bytes());
        Some(Self { bytes })
    }

    /// `text` cut at a character boundary to fit (for messages, where the start matters most),
    /// ending in `…` when it was cut so a reader knows; NUL characters become spaces.
    pub fn truncated(text: &str) -> Self {
        const MORE: &str = "…";
        let fits = text.len() <= N;
        let room = if fits || N < 2 * MORE.len() {
            N
        } else {
            N - MORE.len()
        };
        let mut end = text.len().min(room);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0; N];
        let tail = if fits || room == N { "" } else { MORE };
        for (b, s) in bytes
            .iter_mut()
            .zip(text[..end].bytes().chain(tail.bytes()))
        {
            *b = if s == 0 { b' ' } else { s };
        }
        Self { bytes }
    }

    /// The text, or an error when a peer wrote bytes that are not UTF-8.
    pub fn as_str(&self) -> Result<&str, std::str::Utf8Error> {
        let len = self.bytes.iter().position(|b| *b == 0).unwrap_or(N);
        std::str::from_utf8(&self.bytes[..len])
    }

    /// The raw bytes.
    pub fn as_bytes(&self) -> &[u8; N] {
        &self.bytes
    }
}

impl<const N: usize> std::fmt::Debug for FixedText<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.as_str() {
            Ok(s) => write!(f, "{s:?}"),
            Err(_) => write!(f, "<not UTF-8: {:?}>", &self.bytes[..]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trips_and_refuses_what_does_not_fit() {
        let t = FixedText::<8>::new("abc").expect("fits");
        assert_eq!(t.as_str(), Ok("abc"));
        assert_eq!(
            FixedText::<8>::new("12345678").expect("fits").as_str(),
            Ok("12345678")
        );
        assert!(FixedText::<8>::new("123456789").is_none());
        assert!(FixedText::<8>::new("a\0b").is_none());
        // Truncation keeps whole characters.
        assert_eq!(FixedText::<8>::truncated("aé€").as_str(), Ok("aé€"));
        // What is cut says so, within the field.
        assert_eq!(
            FixedText::<8>::truncated("abcdefghij").as_str(),
            Ok("abcde…")
        );
        assert_eq!(FixedText::<8>::truncated("aé€€€").as_str(), Ok("aé…"));
        assert_eq!(FixedText::<4>::truncated("aé€").as_str(), Ok("aé"));
        let mut bad = FixedText::<4>::empty();
        bad.bytes = [0xff, 0xfe, 0, 0];
        assert!(bad.as_str().is_err());
    }
}
