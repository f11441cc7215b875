//! Query text normalization (paper Sec. IV-A: Clio's "get chapstick" becomes "chapstick";
//! granularity modifiers such as "pile of" are kept).

/// Leading phrases that carry the request, not the object ("get", "bring me", "where is", ...).
pub const LEADING_PHRASES: &[&[&str]] = &[
    &["please"],
    &["can", "you"],
    &["could", "you"],
    &["would", "you"],
    &["i", "need"],
    &["i", "want"],
    &["bring", "me"],
    &["get", "me"],
    &["find", "me"],
    &["show", "me"],
    &["hand", "me"],
    &["give", "me"],
    &["pass", "me"],
    &["pick", "up"],
    &["look", "for"],
    &["search", "for"],
    &["where", "is"],
    &["where", "are"],
    &["go", "to"],
    &["get"],
    &["find"],
    &["bring"],
    &["fetch"],
    &["grab"],
    &["locate"],
    &["take"],
    &["retrieve"],
];

/// Determiners dropped after the leading phrase.
pub const ARTICLES: &[&str] = &["the", "a", "an", "some", "my", "any", "all", "me"];

/// Normalizes a query: lowercase, punctuation to spaces (keeping `'` and `-` inside words),
/// repeatedly strip [`LEADING_PHRASES`] and [`ARTICLES`] from the front and a trailing "please".
/// Everything else is kept ("get pile of clothes" -> "pile of clothes"). If nothing would be left,
/// the lowercased words are returned unchanged.
pub fn normalize_query(text: &str) -> String {
    let cleaned: String = text
        .chars()
        .map(|c| {
            if c.is_alphanumeric() || c == '\'' || c == '-' {
                c.to_ascii_lowercase()
            } else {
                ' '
            }
        })
        .collect();
    let words: Vec<&str> = cleaned.split_whitespace().collect();
    let mut w: &[&str] = &words;
    loop {
        let before = w.len();
        for p in LEADING_PHRASES {
            if w.len() > p.len() && w[..p.len()] == **p {
                w = &w[p.len()..];
                break;
            }
        }
        if w.len() > 1 && ARTICLES.contains(&w[0]) {
            w = &w[1..];
        }
        if w.len() == before {
            break;
        }
    }
    if w.len() > 1 && w[w.len() - 1] == "please" {
        w = &w[..w.len() - 1];
    }
    if w.is_empty() {
        words.join(" ")
    } else {
        w.join(" ")
    }
}

/// [`normalize_query`], refusing a text that names nothing: every query entry point (objects,
/// regions, the agent's tools) goes through here, so an empty or punctuation-only text is an error
/// rather than a query for the empty string (whose embedding would rank keyframes and places all
/// the same).
///
/// # Errors
/// [`crate::MemoryError::EmptyQuery`] when the normalized text is empty.
pub fn query_text(text: &str) -> crate::Result<String> {
    let q = normalize_query(text);
    if q.is_empty() {
        return Err(crate::MemoryError::EmptyQuery {
            text: text.to_owned(),
        });
    }
    Ok(q)
}
