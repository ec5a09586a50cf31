//! scikit-learn-compatible TF-IDF: `TfidfVectorizer` with its defaults, plus the few options
//! the baselines need (word n-grams, English stop words, sublinear tf).
//!
//! Semantics, as in scikit-learn 1.9 (`TfidfVectorizer()`):
//! - the text is lower-cased, then tokenised with `(?u)\b\w\w+\b`, i.e. maximal runs of
//!   `[\p{L}\p{N}_]` of at least two characters (Python's `\w`: letters, numbers and the
//!   underscore, but not combining marks or other connector punctuation, which Rust's `\w`
//!   includes). No accent stripping: "café" is one token, a decomposed "cafe\u{301}" is "cafe";
//! - stop words (if enabled) are removed before word n-grams are formed; n-grams are joined by a
//!   single space;
//! - term frequency is the raw count (or `1 + ln(count)` with `sublinear_tf`);
//! - `idf = ln((1 + n) / (1 + df)) + 1` (smooth idf) over the `n` fitted documents;
//! - rows are L2-normalised, so cosine similarity is a dot product; a document without any known
//!   term is the zero vector and scores 0 against everything (itself included).
//!
//! All floating-point work runs in term-index order, so results do not depend on hash order or on
//! the order of the fitted documents.

use std::collections::{BTreeMap, HashMap};
use std::sync::OnceLock;

use regex::Regex;
use serde::{Deserialize, Serialize};

/// What a term is: word n-grams (scikit-learn's `analyzer="word"`) or character n-grams
/// inside word boundaries (`analyzer="char_wb"`: each whitespace-separated word padded with a
/// space on both sides; here words without a letter or digit, such as the " . " between node
/// phrases, are skipped, and stop words never apply, as in scikit-learn).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Analyzer {
    #[default]
    Word,
    CharWb,
}

/// Options of the vectoriser; [`Default`] is scikit-learn's `TfidfVectorizer()`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TfidfOptions {
    /// Inclusive range of n-gram lengths, `(min_n, max_n)` with `1 <= min_n <= max_n`: words,
    /// or characters with [`Analyzer::CharWb`].
    pub ngram_range: (usize, usize),
    /// Remove scikit-learn's [`ENGLISH_STOP_WORDS`] (`stop_words="english"`).
    pub stop_words: bool,
    /// Replace the raw count `tf` by `1 + ln(tf)`.
    pub sublinear_tf: bool,
    #[serde(default)]
    pub analyzer: Analyzer,
}

impl Default for TfidfOptions {
    fn default() -> Self {
        Self {
            ngram_range: (1, 1),
            stop_words: false,
            sublinear_tf: false,
            analyzer: Analyzer::Word,
        }
    }
}

impl TfidfOptions {
    /// The "TF-IDF, 1–2-grams, English stop words, sublinear tf" baseline:
    /// `TfidfVectorizer(ngram_range=(1, 2), stop_words="english", sublinear_tf=True)`.
    pub fn bigram_baseline() -> Self {
        Self {
            ngram_range: (1, 2),
            stop_words: true,
            sublinear_tf: true,
            analyzer: Analyzer::Word,
        }
    }

    /// `TfidfVectorizer(analyzer="char_wb", ngram_range=(3, 5), sublinear_tf=True)`: robust to
    /// inflection and compounding ("storefronts", "red-brick", "multistory").
    pub fn char_grams() -> Self {
        Self {
            ngram_range: (3, 5),
            stop_words: false,
            sublinear_tf: true,
            analyzer: Analyzer::CharWb,
        }
    }
}

/// A sparse, L2-normalised TF-IDF row: `(term index, weight)` sorted by term index.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SparseVec {
    entries: Vec<(usize, f64)>,
}

impl SparseVec {
    /// `(term index, weight)` pairs, sorted by term index, weights non-zero.
    pub fn entries(&self) -> &[(usize, f64)] {
        &self.entries
    }

    /// True for a document without any known term.
    pub fn is_zero(&self) -> bool {
        self.entries.is_empty()
    }
}

/// A fitted vectoriser: vocabulary (terms in sorted order, as scikit-learn numbers them) and idf.
#[derive(Debug, Clone)]
pub struct TfidfModel {
    vocab: HashMap<String, usize>,
    idf: Vec<f64>,
    options: TfidfOptions,
}

impl TfidfModel {
    /// Fit the vocabulary and idf on `docs`. An all-empty corpus gives an empty vocabulary
    /// (scikit-learn raises instead); every document then transforms to the zero vector.
    ///
    /// # Panics
    /// If `options.ngram_range` is not `1 <= min_n <= max_n` (scikit-learn raises too).
    pub fn fit<S: AsRef<str>>(docs: &[S], options: TfidfOptions) -> Self {
        Self::fit_counts(&analyze_all(docs, &options), options)
    }

    /// Fit on `docs` and transform them, analysing each document once.
    pub fn fit_transform<S: AsRef<str>>(
        docs: &[S],
        options: TfidfOptions,
    ) -> (Self, Vec<SparseVec>) {
        let counts = analyze_all(docs, &options);
        let model = Self::fit_counts(&counts, options);
        let rows = counts.iter().map(|c| model.weigh(c)).collect();
        (model, rows)
    }

    /// The L2-normalised TF-IDF row of `doc`; terms outside the vocabulary are ignored.
    pub fn transform(&self, doc: &str) -> SparseVec {
        self.weigh(&count_terms(doc, &self.options))
    }

    /// Number of terms in the vocabulary.
    pub fn vocabulary_len(&self) -> usize {
        self.idf.len()
    }

    /// The idf of `term`, if it is in the vocabulary.
    pub fn idf(&self, term: &str) -> Option<f64> {
        self.vocab.get(term).map(|&i| self.idf[i])
    }

    pub fn options(&self) -> TfidfOptions {
        self.options
    }

    fn fit_counts(counts: &[BTreeMap<String, usize>], options: TfidfOptions) -> Self {
        let mut df: BTreeMap<&str, usize> = BTreeMap::new();
        for doc in counts {
            for term in doc.keys() {
                *df.entry(term.as_str()).or_default() += 1;
            }
        }
        let n = counts.len() as f64;
        let mut vocab = HashMap::with_capacity(df.len());
        let mut idf = Vec::with_capacity(df.len());
        for (index, (term, df)) in df.into_iter().enumerate() {
            vocab.insert(term.to_string(), index);
            idf.push(((1.0 + n) / (1.0 + df as f64)).ln() + 1.0);
        }
        Self {
            vocab,
            idf,
            options,
        }
    }

    fn weigh(&self, counts: &BTreeMap<String, usize>) -> SparseVec {
        let mut entries: Vec<(usize, f64)> = counts
            .iter()
            .filter_map(|(term, &count)| {
                let index = *self.vocab.get(term)?;
                let tf = if self.options.sublinear_tf {
                    1.0 + (count as f64).ln()
                } else {
                    count as f64
                };
                Some((index, tf * self.idf[index]))
            })
            .collect();
        entries.sort_unstable_by_key(|&(index, _)| index);
        let norm = entries.iter().map(|&(_, w)| w * w).sum::<f64>().sqrt();
        if norm > 0.0 {
            for (_, w) in &mut entries {
                *w /= norm;
            }
        }
        SparseVec { entries }
    }
}

/// Cosine similarity of two L2-normalised rows (their dot product); 0 if either is zero.
/// Symmetric bit for bit: the products are summed in term-index order.
pub fn cosine(a: &SparseVec, b: &SparseVec) -> f64 {
    sparse_dot(&a.entries, &b.entries)
}

/// Dot product of two sparse vectors given as `(index, weight)` sorted by index, summed in
/// index order.
pub fn sparse_dot<I: Ord + Copy>(a: &[(I, f64)], b: &[(I, f64)]) -> f64 {
    let (mut i, mut j, mut dot) = (0, 0, 0.0);
    while i < a.len() && j < b.len() {
        match a[i].0.cmp(&b[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                dot += a[i].1 * b[j].1;
                i += 1;
                j += 1;
            }
        }
    }
    dot
}

/// Fit on `docs` and return their pairwise cosine matrix (scikit-learn's
/// `cosine_similarity(TfidfVectorizer(...).fit_transform(docs))`; empty rows score 0).
pub fn pairwise_cosine<S: AsRef<str>>(docs: &[S], options: TfidfOptions) -> Vec<Vec<f64>> {
    let (_, rows) = TfidfModel::fit_transform(docs, options);
    rows.iter()
        .map(|a| rows.iter().map(|b| cosine(a, b)).collect())
        .collect()
}

/// scikit-learn's default tokeniser: lower-case, then maximal runs of `[\p{L}\p{N}_]` of at
/// least two characters.
pub fn tokenize(text: &str) -> Vec<String> {
    static TOKEN: OnceLock<Regex> = OnceLock::new();
    let token = TOKEN.get_or_init(|| Regex::new(r"[\p{L}\p{N}_]{2,}").expect("valid token regex"));
    token
        .find_iter(&text.to_lowercase())
        .map(|m| m.as_str().to_string())
        .collect()
}

/// The terms of `text` as the vectoriser counts them: tokens, minus stop words, as word n-grams.
pub fn analyze(text: &str, options: &TfidfOptions) -> Vec<String> {
    let (min_n, max_n) = options.ngram_range;
    assert!(
        1 <= min_n && min_n <= max_n,
        "invalid ngram_range ({min_n}, {max_n}): need 1 <= min_n <= max_n"
    );
    if options.analyzer == Analyzer::CharWb {
        return char_wb_ngrams(text, min_n, max_n);
    }
    let mut tokens = tokenize(text);
    if options.stop_words {
        tokens.retain(|t| !is_stop_word(t));
    }
    if (min_n, max_n) == (1, 1) {
        return tokens;
    }
    let mut terms = Vec::new();
    for n in min_n..=max_n.min(tokens.len()) {
        terms.extend(tokens.windows(n).map(|w| w.join(" ")));
    }
    terms
}

/// scikit-learn's `_char_wb_ngrams` on the lower-cased text: for each whitespace-separated
/// word (with a letter or digit), padded as `" word "`, every run of `min_n..=max_n`
/// characters; a padded word shorter than `min_n` counts once, whole.
fn char_wb_ngrams(text: &str, min_n: usize, max_n: usize) -> Vec<String> {
    let mut grams = Vec::new();
    for word in text.to_lowercase().split_whitespace() {
        if !word.chars().any(char::is_alphanumeric) {
            continue;
        }
        let padded: Vec<char> = std::iter::once(' ')
            .chain(word.chars())
            .chain(std::iter::once(' '))
            .collect();
        for n in min_n..=max_n {
            if padded.len() <= n {
                grams.push(padded.iter().collect());
                break;
            }
            grams.extend(padded.windows(n).map(|w| w.iter().collect::<String>()));
        }
    }
    grams
}

/// True if `word` (lower-case) is one of scikit-learn's English stop words.
pub fn is_stop_word(word: &str) -> bool {
    ENGLISH_STOP_WORDS.binary_search(&word).is_ok()
}

fn count_terms(doc: &str, options: &TfidfOptions) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for term in analyze(doc, options) {
        *counts.entry(term).or_default() += 1;
    }
    counts
}

fn analyze_all<S: AsRef<str>>(docs: &[S], options: &TfidfOptions) -> Vec<BTreeMap<String, usize>> {
    docs.iter()
        .map(|d| count_terms(d.as_ref(), options))
        .collect()
}

/// scikit-learn's `ENGLISH_STOP_WORDS` (318 words, copied from scikit-learn 1.9.1,
/// `sklearn.feature_extraction._stop_words`), sorted so that lookups can binary-search.
pub const ENGLISH_STOP_WORDS: [&str; 318] = [
    "a",
    "about",
    "above",
    "across",
    "after",
    "afterwards",
    "again",
    "against",
    "all",
    "almost",
    "alone",
    "along",
    "already",
    "also",
    "although",
    "always",
    "am",
    "among",
    "amongst",
    "amoungst",
    "amount",
    "an",
    "and",
    "another",
    "any",
    "anyhow",
    "anyone",
    "anything",
    "anyway",
    "anywhere",
    "are",
    "around",
    "as",
    "at",
    "back",
    "be",
    "became",
    "because",
    "become",
    "becomes",
    "becoming",
    "been",
    "before",
    "beforehand",
    "behind",
    "being",
    "below",
    "beside",
    "besides",
    "between",
    "beyond",
    "bill",
    "both",
    "bottom",
    "but",
    "by",
    "call",
    "can",
    "cannot",
    "cant",
    "co",
    "con",
    "could",
    "couldnt",
    "cry",
    "de",
    "describe",
    "detail",
    "do",
    "done",
    "down",
    "due",
    "during",
    "each",
    "eg",
    "eight",
    "either",
    "eleven",
    "else",
    "elsewhere",
    "empty",
    "enough",
    "etc",
    "even",
    "ever",
    "every",
    "everyone",
    "everything",
    "everywhere",
    "except",
    "few",
    "fifteen",
    "fifty",
    "fill",
    "find",
    "fire",
    "first",
    "five",
    "for",
    "former",
    "formerly",
    "forty",
    "found",
    "four",
    "from",
    "front",
    "full",
    "further",
    "get",
    "give",
    "go",
    "had",
    "has",
    "hasnt",
    "have",
    "he",
    "hence",
    "her",
    "here",
    "hereafter",
    "hereby",
    "herein",
    "hereupon",
    "hers",
    "herself",
    "him",
    "himself",
    "his",
    "how",
    "however",
    "hundred",
    "i",
    "ie",
    "if",
    "in",
    "inc",
    "indeed",
    "interest",
    "into",
    "is",
    "it",
    "its",
    "itself",
    "keep",
    "last",
    "latter",
    "latterly",
    "least",
    "less",
    "ltd",
    "made",
    "many",
    "may",
    "me",
    "meanwhile",
    "might",
    "mill",
    "mine",
    "more",
    "moreover",
    "most",
    "mostly",
    "move",
    "much",
    "must",
    "my",
    "myself",
    "name",
    "namely",
    "neither",
    "never",
    "nevertheless",
    "next",
    "nine",
    "no",
    "nobody",
    "none",
    "noone",
    "nor",
    "not",
    "nothing",
    "now",
    "nowhere",
    "of",
    "off",
    "often",
    "on",
    "once",
    "one",
    "only",
    "onto",
    "or",
    "other",
    "others",
    "otherwise",
    "our",
    "ours",
    "ourselves",
    "out",
    "over",
    "own",
    "part",
    "per",
    "perhaps",
    "please",
    "put",
    "rather",
    "re",
    "same",
    "see",
    "seem",
    "seemed",
    "seeming",
    "seems",
    "serious",
    "several",
    "she",
    "should",
    "show",
    "side",
    "since",
    "sincere",
    "six",
    "sixty",
    "so",
    "some",
    "somehow",
    "someone",
    "something",
    "sometime",
    "sometimes",
    "somewhere",
    "still",
    "such",
    "system",
    "take",
    "ten",
    "than",
    "that",
    "the",
    "their",
    "them",
    "themselves",
    "then",
    "thence",
    "there",
    "thereafter",
    "thereby",
    "therefore",
    "therein",
    "thereupon",
    "these",
    "they",
    "thick",
    "thin",
    "third",
    "this",
    "those",
    "though",
    "three",
    "through",
    "throughout",
    "thru",
    "thus",
    "to",
    "together",
    "too",
    "top",
    "toward",
    "towards",
    "twelve",
    "twenty",
    "two",
    "un",
    "under",
    "until",
    "up",
    "upon",
    "us",
    "very",
    "via",
    "was",
    "we",
    "well",
    "were",
    "what",
    "whatever",
    "when",
    "whence",
    "whenever",
    "where",
    "whereafter",
    "whereas",
    "whereby",
    "wherein",
    "whereupon",
    "wherever",
    "whether",
    "which",
    "while",
    "whither",
    "who",
    "whoever",
    "whole",
    "whom",
    "whose",
    "why",
    "will",
    "with",
    "within",
    "without",
    "would",
    "yet",
    "you",
    "your",
    "yours",
    "yourself",
    "yourselves",
];

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_close(actual: f64, expected: f64, tol: f64) {
        assert!(
            (actual - expected).abs() <= tol,
            "expected {expected}, got {actual}"
        );
    }

    #[test]
    fn stop_word_list_is_sorted_and_complete() {
        assert!(ENGLISH_STOP_WORDS.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(ENGLISH_STOP_WORDS.len(), 318);
        assert!(is_stop_word("the") && is_stop_word("amoungst") && is_stop_word("yourselves"));
        assert!(!is_stop_word("building"));
    }

    #[test]
    fn tokenizes_like_python() {
        // Python: re.findall(r"(?u)\b\w\w+\b", s.lower())
        assert_eq!(tokenize("Café au lait"), vec!["café", "au", "lait"]);
        assert_eq!(tokenize("O'Neil x-ray a_b"), vec!["neil", "ray", "a_b"]);
        // A combining acute accent is not a word character in Python.
        assert_eq!(tokenize("cafe\u{301} déjà"), vec!["cafe", "déjà"]);
        // Connector punctuation other than '_' splits (Rust's \w would keep it).
        assert_eq!(tokenize("ab\u{203f}cd 42nd I 7"), vec!["ab", "cd", "42nd"]);
        assert_eq!(tokenize("GOTHAM Straße"), vec!["gotham", "straße"]);
        assert!(tokenize("").is_empty());
    }

    #[test]
    fn ngrams_after_stop_words() {
        let options = TfidfOptions::bigram_baseline();
        assert_eq!(
            analyze("The red chair next to the table", &options),
            vec!["red", "chair", "table", "red chair", "chair table"]
        );
        let only_bigrams = TfidfOptions {
            ngram_range: (2, 2),
            ..TfidfOptions::default()
        };
        assert_eq!(
            analyze("a big red door", &only_bigrams),
            vec!["big red", "red door"]
        );
        assert!(analyze("door", &only_bigrams).is_empty());
    }

    #[test]
    fn reference_parity_values() {
        // REFERENCE.md §3.
        let docs = [
            "The red chair next to the table",
            "a table and a lamp",
            "Red lamp, red chair!",
            "",
        ];
        let sim = pairwise_cosine(&docs, TfidfOptions::default());
        assert_close(sim[0][1], 0.147989, 1e-6);
        assert_close(sim[0][2], 0.344315, 1e-6);
        assert_close(sim[1][2], 0.214904, 1e-6);
        for (i, row) in sim.iter().enumerate() {
            assert_eq!(row[3], 0.0);
            assert_eq!(sim[3][i], 0.0);
            if i < 3 {
                assert_close(row[i], 1.0, 1e-12);
            }
        }
    }

    #[test]
    fn idf_and_transform_of_unknown_terms() {
        let model = TfidfModel::fit(&["red door", "red wall"], TfidfOptions::default());
        assert_eq!(model.vocabulary_len(), 3);
        assert_close(model.idf("red").unwrap(), 1.0, 1e-15);
        assert_close(model.idf("door").unwrap(), (3.0f64 / 2.0).ln() + 1.0, 1e-15);
        assert!(model.transform("blue window").is_zero());
        let v = model.transform("door door");
        assert_eq!(v.entries().len(), 1);
        assert_close(v.entries()[0].1, 1.0, 1e-15);
    }

    #[test]
    fn empty_corpus_is_all_zero() {
        let sim = pairwise_cosine(&["", "a ."], TfidfOptions::default());
        assert_eq!(sim, vec![vec![0.0, 0.0], vec![0.0, 0.0]]);
    }

    /// scikit-learn 1.9: `TfidfVectorizer(analyzer="char_wb", ngram_range=(3, 5),
    /// sublinear_tf=True)` on these documents has 130 terms and these cosines.
    #[test]
    fn char_grams_match_scikit_learn() {
        let docs = [
            "The red chair next to the table",
            "a table and a lamp",
            "Red lamp, red chair!",
            "",
            "storefronts multistory",
        ];
        let model = TfidfModel::fit(&docs, TfidfOptions::char_grams());
        assert_eq!(model.vocabulary_len(), 130);
        let mut grams = analyze("a Lamp!", &TfidfOptions::char_grams());
        grams.sort();
        assert_eq!(
            grams,
            [
                " a ", " la", " lam", " lamp", "amp", "amp!", "amp! ", "lam", "lamp", "lamp!",
                "mp!", "mp! ", "p! "
            ]
        );
        let c = pairwise_cosine(&docs, TfidfOptions::char_grams());
        for (i, j, want) in [
            (0, 1, 0.227981),
            (0, 2, 0.30789),
            (1, 2, 0.140082),
            (4, 4, 1.0),
        ] {
            assert!((c[i][j] - want).abs() < 1e-6, "({i}, {j}): {}", c[i][j]);
        }
        assert_eq!(c[3][0], 0.0);
        assert!(analyze(" . , ", &TfidfOptions::char_grams()).is_empty());
    }
}
