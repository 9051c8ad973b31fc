//! Tables of a job file that only the irl CLI reads: they tell `irl run`
//! (and `irl submit`) how to make the demonstrations before the job is
//! sent. The service does not read them; a client that sends the job file
//! as it is (the web console, a script) is told so in these words.

use crate::SpecError;

/// The tables the CLI reads and the service does not.
pub const CLIENT_TABLES: [&str; 2] = ["expert", "pilot"];

/// The first CLI-only table of `toml_text`, as the error that says what
/// to do instead; None if it has none (or is not TOML: the service's own
/// parse names that).
pub fn client_only_table(toml_text: &str) -> Option<SpecError> {
    let tables: toml::Table = toml_text.parse().ok()?;
    let table = CLIENT_TABLES.into_iter().find(|t| tables.contains_key(*t))?;
    Some(SpecError::new(
        table,
        format!(
            "the [{table}] table tells the irl CLI (irl run, irl submit) how to make the demonstrations; the service does not \
             read it: record the demos first (irl run or irl submit make them from this file), then send the job without [{table}] \
             and with the demo file"
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cli_only_table_is_named_with_what_to_do() {
        let e = client_only_table("name = \"x\"\n[expert]\nepisodes = 10\n").unwrap();
        assert_eq!(e.field, "expert");
        assert!(e.message.contains("record the demos first"), "{e}");
        assert_eq!(client_only_table("name = \"x\"\n[pilot]\nepisodes = 3\n").unwrap().field, "pilot");
        assert!(client_only_table("name = \"x\"\n[demos]\npath = \"d.safetensors\"\n").is_none());
        assert!(client_only_table("not toml [").is_none());
    }
}
