//! An error and its sources in one line, as `anyhow` prints `{:#}`: for a message a library
//! logs or sends on. An error's own text leaves its sources out, so that a chain printed this
//! way names each cause once.

/// `e`'s text and each of its sources' after it, joined by ": ".
pub fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut line = e.to_string();
    let mut next = e.source();
    while let Some(cause) = next {
        line.push_str(": ");
        line.push_str(&cause.to_string());
        next = cause.source();
    }
    line
}

/// Text a user or a client gave, as an error line shows it: control characters escaped (none reaches
/// the operator's terminal), at most [`SHOWN`] characters of it.
pub fn shown(text: &str) -> String {
    let escaped: String = text.escape_debug().collect();
    match escaped.char_indices().nth(SHOWN) {
        Some((end, _)) => format!("{}… ({} characters)", &escaped[..end], text.chars().count()),
        None => escaped,
    }
}

/// How much of a client's text an error line shows.
pub const SHOWN: usize = 40;

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("reading a.toml")]
    struct Outer {
        #[source]
        source: std::io::Error,
    }

    #[test]
    fn names_each_cause_once_in_order() {
        let e = Outer {
            source: std::io::Error::other("disk on fire"),
        };
        assert_eq!(chain(&e), "reading a.toml: disk on fire");
        assert_eq!(chain(&e.source), "disk on fire");
    }
}
