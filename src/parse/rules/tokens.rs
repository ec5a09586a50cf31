//! A hand-written tokenizer: words, numbers, punctuation and quoted text, in one pass.

/// What a token is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A word (letters, digits, inner hyphens and apostrophes): "multi-story", "Joe's", "5th".
    Word,
    /// Digits only: "12".
    Number,
    /// One punctuation character: `,` `.` `;` `:` `)` `(` `!` `?`.
    Punct,
    /// Text between quotes, without the quotes and trailing punctuation: `GOTHAM`.
    Quoted,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Token {
    pub kind: Kind,
    /// The text as written (quoted text without quotes).
    pub text: String,
    /// Lower-case form with typographic apostrophes made straight.
    pub lower: String,
}

impl Token {
    fn new(kind: Kind, text: &str) -> Self {
        let text = text.replace('’', "'");
        Self {
            kind,
            lower: text.to_lowercase(),
            text,
        }
    }

    /// The lower-case text of a word or number token.
    pub fn word(&self) -> Option<&str> {
        matches!(self.kind, Kind::Word | Kind::Number).then_some(self.lower.as_str())
    }

    pub fn is_punct(&self, c: char) -> bool {
        self.kind == Kind::Punct && self.text.starts_with(c)
    }

    /// Starts with an upper-case letter ("Verizon", "GOTHAM", "7-Eleven" counts via digits).
    pub fn is_capitalised(&self) -> bool {
        self.kind == Kind::Word
            && self
                .text
                .chars()
                .next()
                .is_some_and(|c| c.is_uppercase() || c.is_ascii_digit())
    }
}

fn is_word_char(c: char) -> bool {
    c.is_alphanumeric()
}

fn is_inner(c: char) -> bool {
    matches!(c, '-' | '\'' | '’' | '&' | '/')
}

fn opening_quote(c: char) -> Option<char> {
    match c {
        '"' => Some('"'),
        '“' => Some('”'),
        '„' => Some('”'),
        '‘' => Some('’'),
        '«' => Some('»'),
        _ => None,
    }
}

/// Longest quoted span kept (longer ones are cut): keeps attributes within graph limits.
const MAX_QUOTED_CHARS: usize = 120;

/// Split text into tokens. Linear in the input; never panics.
pub fn tokenize(text: &str) -> Vec<Token> {
    let chars: Vec<(usize, char)> = text.char_indices().collect();
    let mut tokens = Vec::with_capacity(chars.len() / 4 + 1);
    let mut i = 0;
    let n = chars.len();
    let byte_at = |k: usize| if k < n { chars[k].0 } else { text.len() };
    while i < n {
        let c = chars[i].1;
        if c.is_whitespace() {
            i += 1;
            continue;
        }
        if let Some(close) =
            opening_quote(c).or_else(|| single_quote_opens(&chars, i).then_some('\''))
        {
            // Find the closing quote on the same stretch (at most MAX_QUOTED_CHARS*4 chars ahead).
            let limit = (i + 1 + MAX_QUOTED_CHARS * 4).min(n);
            let mut j = i + 1;
            let mut found = None;
            while j < limit {
                let d = chars[j].1;
                let closes = d == close || (close == '”' && d == '"') || (close == '"' && d == '”');
                if closes && (close != '\'' || single_quote_closes(&chars, j)) {
                    found = Some(j);
                    break;
                }
                j += 1;
            }
            if let Some(j) = found {
                let inner = text[byte_at(i + 1)..byte_at(j)]
                    .trim()
                    .trim_end_matches([',', '.', ';', ':', '!'])
                    .trim();
                if !inner.is_empty() {
                    let cut: String = inner.chars().take(MAX_QUOTED_CHARS).collect();
                    let cut = cut.replace('"', "'");
                    tokens.push(Token::new(Kind::Quoted, &cut));
                }
                i = j + 1;
            } else {
                i += 1; // a stray quote: ignore it
            }
            continue;
        }
        if is_word_char(c) {
            let start = i;
            let mut j = i + 1;
            while j < n {
                let d = chars[j].1;
                if is_word_char(d) {
                    j += 1;
                } else if is_inner(d) && j + 1 < n && is_word_char(chars[j + 1].1) {
                    j += 2;
                } else {
                    break;
                }
            }
            let word = &text[byte_at(start)..byte_at(j)];
            let kind = if word.chars().all(|c| c.is_ascii_digit()) {
                Kind::Number
            } else {
                Kind::Word
            };
            tokens.push(Token::new(kind, word));
            i = j;
            continue;
        }
        if c == '&' {
            tokens.push(Token::new(Kind::Word, "&"));
        } else if c.is_ascii_punctuation() || matches!(c, '–' | '—' | '…') {
            let p = match c {
                '–' | '—' => ",",
                _ => &text[byte_at(i)..byte_at(i + 1)],
            };
            tokens.push(Token::new(Kind::Punct, p));
        }
        i += 1;
    }
    tokens
}

/// A straight single quote opens a quotation when it follows a space (or the start) and is
/// followed by a letter: `'OPEN'` but not `Joe's`.
fn single_quote_opens(chars: &[(usize, char)], i: usize) -> bool {
    chars[i].1 == '\''
        && (i == 0 || !chars[i - 1].1.is_alphanumeric())
        && chars.get(i + 1).is_some_and(|(_, c)| c.is_alphanumeric())
}

fn single_quote_closes(chars: &[(usize, char)], j: usize) -> bool {
    chars.get(j + 1).is_none_or(|(_, c)| !c.is_alphanumeric())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(text: &str) -> Vec<(Kind, String)> {
        tokenize(text)
            .into_iter()
            .map(|t| (t.kind, t.text))
            .collect()
    }

    #[test]
    fn words_numbers_quotes_and_punctuation() {
        let t =
            kinds("1. A multi-story shop called Joe's, with “SILVER STAR DELI.” 2) sign 'OPEN'");
        let texts: Vec<&str> = t.iter().map(|(_, s)| s.as_str()).collect();
        assert_eq!(
            texts,
            vec![
                "1",
                ".",
                "A",
                "multi-story",
                "shop",
                "called",
                "Joe's",
                ",",
                "with",
                "SILVER STAR DELI",
                "2",
                ")",
                "sign",
                "OPEN"
            ]
        );
        assert_eq!(t[0].0, Kind::Number);
        assert_eq!(t[9].0, Kind::Quoted);
        assert_eq!(t[13].0, Kind::Quoted);
    }

    #[test]
    fn stray_quotes_and_odd_input_do_not_panic() {
        for s in [
            "\"",
            "“unterminated",
            "'",
            "a'b'c",
            "——",
            "é\"ü",
            "12.5",
            "…",
        ] {
            let _ = tokenize(s);
        }
        assert_eq!(kinds("12.5")[0].0, Kind::Number);
    }
}
