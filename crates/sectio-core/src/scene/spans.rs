//! Where a field is written, from the TOML parser's own spans.
//!
//! The scene text is parsed once into toml's spanned document (`toml::de::DeTable`, every
//! key and value with its byte range), and errors find their position there: a field's
//! dotted path (`blades[1].width`, `object.pin[0].face`) leads to the key as it is
//! written, whether in a table, an inline table, a dotted key or quotes; a position the
//! parser or serde reports leads back to the path of the field written there.
//!
//! # Decision: the parser's spans, not a key finder of our own
//!
//! The first version searched the text for keys line by line. It could not see inline
//! tables, quoted or dotted keys, and fell back to the table header or 1:1. The parser
//! already knows where everything is, so asking it is both simpler and right.

use std::ops::Range;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// The scene text and its spanned document.
pub struct Doc<'a> {
    pub text: &'a str,
    root: Spanned<DeTable<'a>>,
    /// The first syntax error, if the text is not valid TOML (the document then holds
    /// what the parser could recover).
    pub error: Option<toml::de::Error>,
}

/// One step of a dotted path: a key, and an index into the array it holds.
fn segments(field: &str) -> impl Iterator<Item = (&str, Option<usize>)> {
    field.split('.').map(|seg| match seg.split_once('[') {
        Some((name, rest)) => (name, rest.trim_end_matches(']').parse().ok()),
        None => (seg, None),
    })
}

/// A key as it would be written in a path: bare when it can be, else quoted.
fn show_key(key: &str) -> String {
    let bare = !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if bare {
        key.to_string()
    } else {
        format!("{key:?}")
    }
}

fn contains(span: &Range<usize>, offset: usize) -> bool {
    span.start <= offset && offset < span.end.max(span.start + 1)
}

impl<'a> Doc<'a> {
    pub fn parse(text: &'a str) -> Doc<'a> {
        let (root, errors) = DeTable::parse_recoverable(text);
        Doc {
            text,
            root,
            error: errors.into_iter().next(),
        }
    }

    /// Line and column (1-based, in characters) of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let mut end = offset.min(self.text.len());
        while !self.text.is_char_boundary(end) {
            end -= 1;
        }
        let before = &self.text[..end];
        let line = before.matches('\n').count() + 1;
        let col = before
            .rfind('\n')
            .map_or(before, |i| &before[i + 1..])
            .chars()
            .count()
            + 1;
        (line, col)
    }

    /// Where `field` is written: its key, or, when the field is absent, the nearest
    /// enclosing table or array element that is there.
    pub fn span_of(&self, field: &str) -> Option<Range<usize>> {
        let mut table = Some(self.root.get_ref());
        let mut best = None;
        for (name, index) in segments(field) {
            let Some((key, value)) =
                table.and_then(|t| t.iter().find(|(k, _)| *k.get_ref() == name))
            else {
                break;
            };
            best = Some(key.span());
            let mut value = value;
            if let Some(i) = index {
                match value.get_ref() {
                    DeValue::Array(items) if i < items.len() => {
                        value = &items[i];
                        best = Some(value.span());
                    }
                    _ => break,
                }
            }
            table = match value.get_ref() {
                DeValue::Table(t) => Some(t),
                _ => None,
            };
        }
        best
    }

    /// Line and column of `field` (see [`Doc::span_of`]); 1:1 if nothing of it is there.
    pub fn position_of(&self, field: &str) -> (usize, usize) {
        self.span_of(field)
            .map_or((1, 1), |s| self.line_col(s.start))
    }

    /// The value written for `field`, if it is there.
    pub fn value_of(&self, field: &str) -> Option<&DeValue<'a>> {
        let mut value: Option<&DeValue<'a>> = None;
        let mut table = Some(self.root.get_ref());
        for (name, index) in segments(field) {
            let (_, v) = table?.iter().find(|(k, _)| *k.get_ref() == name)?;
            let mut v = v.get_ref();
            if let Some(i) = index {
                match v {
                    DeValue::Array(items) => v = items.get(i)?.get_ref(),
                    _ => return None,
                }
            }
            table = match v {
                DeValue::Table(t) => Some(t),
                _ => None,
            };
            value = Some(v);
        }
        value
    }

    /// The dotted path of the field written at `offset`: the one whose key or value is the
    /// smallest span covering it (empty when it is outside every field).
    pub fn path_at(&self, offset: usize) -> String {
        let mut best: Option<(usize, String)> = None;
        visit(self.root.get_ref(), "", &mut |path, span| {
            if contains(&span, offset) {
                let len = span.end.saturating_sub(span.start);
                if best.as_ref().is_none_or(|(l, _)| len <= *l) {
                    best = Some((len, path.to_string()));
                }
            }
        });
        best.map(|(_, p)| p).unwrap_or_default()
    }
}

impl Doc<'_> {
    /// The path of the table that holds the key written nearest before `offset` (where a
    /// key the parser refused, such as a duplicate, belongs).
    pub fn table_before(&self, offset: usize) -> String {
        let mut best: Option<(usize, String)> = None;
        visit(self.root.get_ref(), "", &mut |path, span| {
            if span.start < offset && best.as_ref().is_none_or(|(s, _)| span.start >= *s) {
                best = Some((span.start, path.to_string()));
            }
        });
        let path = best.map(|(_, p)| p).unwrap_or_default();
        match path.rsplit_once('.') {
            Some((parent, _)) => parent.to_string(),
            None => String::new(),
        }
    }
}

/// Every key and value under `table`, with its path and span (tables in arrays get their
/// index in the path; a table's header and body are not one span in toml's document, so
/// each key is visited on its own).
fn visit(table: &DeTable<'_>, prefix: &str, f: &mut dyn FnMut(&str, Range<usize>)) {
    for (key, value) in table.iter() {
        let path = if prefix.is_empty() {
            show_key(key.get_ref())
        } else {
            format!("{prefix}.{}", show_key(key.get_ref()))
        };
        f(&path, key.span());
        f(&path, value.span());
        match value.get_ref() {
            DeValue::Table(t) => visit(t, &path, f),
            DeValue::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    if let DeValue::Table(t) = item.get_ref() {
                        let at = format!("{path}[{i}]");
                        f(&at, item.span());
                        visit(t, &at, f);
                    }
                }
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "[object]\nsize = [0.3, 0.1, 0.1]\nstep = 0.05\npin = [{ face = \"left\" }, { min = [0, 0, 0], max = [1, 1, 1] }]\n\n[[blades]]\nname = \"a\"\n\n[[blades]]\nname = \"b\"\nwidth = 0.1\n\n[material]\nstructural.stiffness = 3.0\n";

    #[test]
    fn fields_are_found_where_they_are_written() {
        let d = Doc::parse(TEXT);
        assert!(d.error.is_none());
        assert_eq!(d.position_of("object.step"), (3, 1));
        assert_eq!(d.position_of("blades[1].width"), (11, 1));
        assert_eq!(d.position_of("object.pin[1].max"), (4, 46));
        assert_eq!(d.position_of("material.structural.stiffness"), (14, 12));
        // Absent: the nearest thing that is there.
        assert_eq!(d.position_of("blades[0].width"), d.position_of("blades[0]"));
        assert_eq!(d.position_of("nothing.at.all"), (1, 1));
    }

    #[test]
    fn offsets_lead_back_to_paths() {
        let d = Doc::parse(TEXT);
        let at = |needle: &str| TEXT.find(needle).expect("in the text");
        assert_eq!(d.path_at(at("0.05")), "object.step");
        assert_eq!(d.path_at(at("0.1\n\n[m")), "blades[1].width");
        assert_eq!(d.path_at(at("\"left\"")), "object.pin[0].face");
        assert_eq!(d.path_at(at("3.0")), "material.structural.stiffness");
    }
}
