//! SQLite's lexical rules, as far as `gas-etl query` needs them before SQLite parses a query: where names,
//! strings, quoted names and comments start and end, so that the query can be scanned for the tables and
//! columns it names and its vector subscripts (`psi[1]`) rewritten without touching a string or a comment.
//! SQLite's tokenizer (`tokenize.c`) is the reference: `'…'` strings, `"…"`, `` `…` `` and `[…]` quoted names,
//! `--` and `/* */` comments. A `[` right after a name is a subscript instead of a quoted name: SQLite has no
//! subscripts, and `psi[1]` would otherwise read as `psi` with the alias `1`.

/// What one token is.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    /// A name or keyword: its text without quotes (a doubled quote inside read as one), and whether it was quoted.
    Word { value: String, quoted: bool },
    /// A `'…'` string.
    Str,
    /// A number (`12`, `1.5e-3`, `0x1F`).
    Number,
    /// `(`, `)`, `,`, `.`, `*`, and `[` / `]` as subscript brackets.
    Punct(u8),
    /// Whitespace or a comment.
    Space,
    /// Any other operator or character (`=`, `<>`, `||`, `?`, ...).
    Other,
}

/// A token and the byte range it covers in the query.
#[derive(Debug, Clone, PartialEq)]
pub struct Token {
    pub kind: Kind,
    pub start: usize,
    pub end: usize,
}

/// The bytes SQLite allows inside an unquoted name (any byte of a multi-byte UTF-8 character among them).
fn name_byte(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_' || b == b'$' || b >= 0x80
}

/// The offset just past the closing `close` of a quoted run starting at `open` (a doubled `close` inside it is
/// one character when `doubled`); `None` when it is not closed.
fn quoted_end(s: &[u8], open: usize, close: u8, doubled: bool) -> Option<usize> {
    let mut i = open + 1;
    while i < s.len() {
        if s[i] == close {
            if doubled && s.get(i + 1) == Some(&close) {
                i += 2;
                continue;
            }
            return Some(i + 1);
        }
        i += 1;
    }
    None
}

/// The tokens of `sql`; `None` when a string, quoted name or comment is not closed (SQLite then names the fault).
pub fn tokens(sql: &str) -> Option<Vec<Token>> {
    let s = sql.as_bytes();
    let mut out: Vec<Token> = Vec::new();
    let mut i = 0;
    while i < s.len() {
        let b = s[i];
        let after_name =
            matches!(out.last(), Some(Token { kind: Kind::Word { .. }, end, .. }) if *end == i);
        let (kind, end) = match b {
            b' ' | b'\t' | b'\n' | b'\r' | b'\x0c' => {
                let n = s[i..]
                    .iter()
                    .take_while(|c| matches!(c, b' ' | b'\t' | b'\n' | b'\r' | b'\x0c'))
                    .count();
                (Kind::Space, i + n)
            }
            b'-' if s.get(i + 1) == Some(&b'-') => {
                let n = s[i..].iter().take_while(|&&c| c != b'\n').count();
                (Kind::Space, i + n)
            }
            b'/' if s.get(i + 1) == Some(&b'*') => {
                let close = sql[i + 2..].find("*/")?;
                (Kind::Space, i + 2 + close + 2)
            }
            b'\'' => (Kind::Str, quoted_end(s, i, b'\'', true)?),
            b'"' | b'`' | b'[' if !(b == b'[' && after_name) => {
                let (close, doubled) = if b == b'[' { (b']', false) } else { (b, true) };
                let end = quoted_end(s, i, close, doubled)?;
                let inner = &sql[i + 1..end - 1];
                let value = if doubled {
                    let one = (close as char).to_string();
                    inner.replace(&one.repeat(2), &one)
                } else {
                    inner.to_string()
                };
                (
                    Kind::Word {
                        value,
                        quoted: true,
                    },
                    end,
                )
            }
            b'0'..=b'9' => (Kind::Number, number_end(s, i)),
            b'.' if s.get(i + 1).is_some_and(u8::is_ascii_digit) => {
                (Kind::Number, number_end(s, i))
            }
            b'(' | b')' | b',' | b'.' | b'*' | b'[' | b']' => (Kind::Punct(b), i + 1),
            _ if name_byte(b) => {
                let n = s[i..].iter().take_while(|&&c| name_byte(c)).count();
                let value = sql[i..i + n].to_string();
                (
                    Kind::Word {
                        value,
                        quoted: false,
                    },
                    i + n,
                )
            }
            _ => {
                // one character (whole, when it is not ASCII)
                let n = sql[i..].chars().next().map_or(1, char::len_utf8);
                (Kind::Other, i + n)
            }
        };
        out.push(Token {
            kind,
            start: i,
            end,
        });
        i = end;
    }
    Some(out)
}

/// The end of a number starting at `i`: digits, letters (hex digits, the exponent's `e`), `_`, `.`, and a sign
/// right after an exponent's `e`.
fn number_end(s: &[u8], mut i: usize) -> usize {
    let hex = s[i] == b'0' && matches!(s.get(i + 1), Some(b'x' | b'X'));
    while i < s.len() {
        let c = s[i];
        let sign = matches!(c, b'+' | b'-') && !hex && i > 0 && matches!(s[i - 1], b'e' | b'E');
        if !(c.is_ascii_alphanumeric() || c == b'_' || c == b'.' || sign) {
            break;
        }
        i += 1;
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(sql: &str) -> Vec<(Kind, &str)> {
        tokens(sql)
            .unwrap()
            .into_iter()
            .map(|t| (t.kind, &sql[t.start..t.end]))
            .collect()
    }

    fn word(v: &str, quoted: bool) -> Kind {
        Kind::Word {
            value: v.to_string(),
            quoted,
        }
    }

    #[test]
    fn tokens_cover_the_text_and_follow_sqlite() {
        for sql in [
            "SELECT a.b, \"x\"\"y\", `q`, [z w] FROM t -- c\nWHERE s = 'it''s' /* k */ AND n >= 1.5e-3",
            "SELECT psi[1], élan FROM nodes",
            "",
        ] {
            let t = tokens(sql).unwrap();
            // contiguous, in order, covering every byte
            assert_eq!(t.first().map_or(0, |t| t.start), 0);
            assert_eq!(t.last().map_or(0, |t| t.end), sql.len());
            assert!(t.windows(2).all(|w| w[0].end == w[1].start), "{sql}");
        }
        let k = kinds("SELECT \"x\"\"y\", [z w], 'a''b', 0x1F, 2e+5 FROM t");
        assert!(k.contains(&(word("x\"y", true), "\"x\"\"y\"")));
        assert!(k.contains(&(word("z w", true), "[z w]")));
        assert!(k.contains(&(Kind::Str, "'a''b'")));
        assert!(k.contains(&(Kind::Number, "0x1F")));
        assert!(k.contains(&(Kind::Number, "2e+5")));
        // a bracket right after a name is a subscript; after a space it quotes a name
        let k = kinds("psi[1] x [1]");
        assert_eq!(k[1], (Kind::Punct(b'['), "["));
        assert_eq!(k[3], (Kind::Punct(b']'), "]"));
        assert_eq!(k.last().unwrap(), &(word("1", true), "[1]"));
        // comments and strings hide what they hold
        let k = kinds("a -- b[1]\n/* c */ 'd[1]'");
        assert_eq!(
            k.iter()
                .filter(|(k, _)| matches!(k, Kind::Word { .. }))
                .count(),
            1
        );
        assert_eq!(
            kinds("1-2").iter().map(|(_, s)| *s).collect::<Vec<_>>(),
            ["1", "-", "2"]
        );
    }

    #[test]
    fn unclosed_quotes_and_comments_are_refused() {
        for sql in [
            "SELECT 'a",
            "SELECT \"a",
            "SELECT [a",
            "SELECT `a",
            "SELECT 1 /* x",
        ] {
            assert_eq!(tokens(sql), None, "{sql}");
        }
    }
}
