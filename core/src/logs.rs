//! Logged product data: one row per step of a device in the field, read from
//! CSV, JSON Lines or Parquet by a schema (`[logs]` in a job file), into
//! episodes of (state, action) and the state that followed.
//!
//! A row holds an episode id, the named state columns, the named action
//! columns, and optionally a timestamp. Rows of one episode are contiguous;
//! the action of row t took the state of row t to the state of row t+1, so
//! an episode of T rows is T-1 transitions and its last row's action is
//! unused. Other columns are ignored. JSON Lines and Parquet cells may also
//! hold arrays, which count as that many consecutive numbers.
//!
//! Every cell is checked before anything is returned: a file with one bad
//! cell is refused whole, with the file, the row (1 is the first data row)
//! and the column named.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::demos::Demos;
use crate::space::Space;
use crate::trajectory::Segment;

/// `[logs]`: where the logs are and which columns mean what.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogSchema {
    /// The log file, relative to the job file: `.csv`, `.jsonl` (or
    /// `.ndjson`), or `.parquet`.
    pub path: String,
    /// The column of episode ids (numbers or strings).
    #[serde(default = "default_episode_column")]
    pub episode: String,
    /// State columns, in the order the model and the policy see them.
    pub states: Vec<String>,
    /// Action columns.
    pub actions: Vec<String>,
    /// A timestamp column (seconds, any origin); when given it must increase
    /// within each episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamp: Option<String>,
    /// The actions are levels 0..n-1 of a discrete control (one action
    /// column of integers); unset: continuous.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub discrete_actions: Option<usize>,
}

fn default_episode_column() -> String {
    "episode".into()
}

/// A log that cannot be read or written, or a schema that cannot read one:
/// what is wrong, and where.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LogError {
    /// The file as a whole: unreadable, not in its format, without a column
    /// the schema names, without rows, or (writing) not writable.
    #[error("{file}: {message}")]
    File {
        /// The file's path, as given.
        file: String,
        /// What is wrong with it.
        message: String,
    },
    /// One cell: not a finite number, of another width than row 1's, not a
    /// level of the discrete control, a timestamp that does not increase,
    /// or the episode id of an episode that is not contiguous or has one row.
    #[error("{file}: row {row}, column '{column}': {message}")]
    Cell {
        /// The file's path, as given.
        file: String,
        /// The data row, 1 for the first (a CSV header row not counted).
        row: usize,
        /// The column's name.
        column: String,
        /// What is wrong with the cell.
        message: String,
    },
    /// The schema itself (`[logs]` in a job file).
    #[error("logs.{field}: {message}")]
    Schema {
        /// The schema field at fault: `path`, `states`, `actions` or
        /// `discrete_actions`.
        field: &'static str,
        /// What is wrong, and what is accepted.
        message: String,
    },
}

/// One cell as read, before it is checked.
#[derive(Clone, Debug, PartialEq)]
enum Cell {
    Number(f64),
    Text(String),
    Array(Vec<Cell>),
    Missing,
}

impl Cell {
    /// The numbers this cell holds, or why it holds none.
    fn numbers(&self, out: &mut Vec<f64>) -> Result<(), Problem> {
        match self {
            Cell::Number(x) if x.is_finite() => out.push(*x),
            Cell::Number(x) => return Err(format!("{x} is not a finite number").into()),
            Cell::Text(t) if t.trim().is_empty() => return Err("empty".into()),
            Cell::Text(t) => match t.trim().parse::<f64>() {
                Ok(x) if x.is_finite() => out.push(x),
                Ok(_) => return Err(format!("'{t}' is not a finite number").into()),
                Err(_) => return Err(format!("'{t}' is not a number").into()),
            },
            Cell::Array(items) => {
                for item in items {
                    if matches!(item, Cell::Array(_)) {
                        return Err("nested arrays are not supported".into());
                    }
                    item.numbers(out)?;
                }
            }
            Cell::Missing => return Err("missing".into()),
        }
        Ok(())
    }

    fn episode_key(&self) -> Result<String, Problem> {
        match self {
            Cell::Number(x) if x.is_finite() => Ok(format!("{x}")),
            Cell::Text(t) if !t.trim().is_empty() => Ok(t.trim().to_string()),
            Cell::Missing | Cell::Text(_) => Err("empty".into()),
            other => Err(format!("{other:?} is not an episode id").into()),
        }
    }
}

/// What is wrong with a cell or a file, before it is put in a [`LogError`]
/// with the file, row and column.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Problem(String);

impl From<String> for Problem {
    fn from(message: String) -> Self {
        Self(message)
    }
}

impl From<&str> for Problem {
    fn from(message: &str) -> Self {
        Self(message.to_string())
    }
}

/// One logged step: the state numbers and the action numbers.
type StateAction = (Vec<f32>, Vec<f32>);

/// A file read as named columns of cells (only the columns asked for).
struct Table {
    rows: usize,
    columns: HashMap<String, Vec<Cell>>,
    /// Every column the file has, to name them when one is missing.
    available: Vec<String>,
}

/// Logged episodes and what the schema says of them.
#[derive(Clone, Debug, PartialEq)]
pub struct Logs {
    /// The schema they were read by.
    pub schema: LogSchema,
    /// Numbers per state (a column holding arrays counts as several).
    pub state_dim: usize,
    /// `Discrete { n }` for a schema with `discrete_actions = n`; otherwise
    /// an unbounded box as wide as the action columns' numbers
    /// ([`Logs::to_demos`] bounds it by the logged range).
    pub action_space: Space,
    /// Whole episodes; rewards are zeros (logs have none), `truncated` set:
    /// an episode ends where its log ends.
    pub episodes: Vec<Segment>,
}

impl Logs {
    /// The episodes as a demo file of this schema's spaces: what the client
    /// uploads for a dynamics job. The observation bounds, and a continuous
    /// action's, are the logged minimum and maximum of each number (a model
    /// knows nothing beyond them).
    pub fn to_demos(&self) -> Demos {
        let states =
            self.episodes.iter().flat_map(|e| e.observations.chunks(self.state_dim).chain(std::iter::once(e.final_observation.as_slice())));
        let (low, high) = logged_range(states, self.state_dim);
        let action_space = match &self.action_space {
            Space::Box { low, .. } => {
                let dim = low.len();
                let (low, high) = logged_range(self.episodes.iter().flat_map(|e| e.actions.chunks(dim)), dim);
                Space::vector(low, high)
            }
            discrete => discrete.clone(),
        };
        let name = Path::new(&self.schema.path).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        Demos { env_id: format!("logs:{name}"), observation_space: Space::vector(low, high), action_space, episodes: self.episodes.clone() }
    }

    /// Transitions over all episodes: each episode's rows but its last.
    pub fn num_transitions(&self) -> usize {
        self.episodes.iter().map(Segment::len).sum()
    }
}

/// Per-number minimum and maximum of `rows`.
fn logged_range<'a>(rows: impl Iterator<Item = &'a [f32]>, dim: usize) -> (Vec<f32>, Vec<f32>) {
    let mut low = vec![f32::INFINITY; dim];
    let mut high = vec![f32::NEG_INFINITY; dim];
    for row in rows {
        for (k, &x) in row.iter().enumerate() {
            low[k] = low[k].min(x);
            high[k] = high[k].max(x);
        }
    }
    (low, high)
}

impl LogSchema {
    /// Checks the schema without reading the file: at least one state and
    /// one action column, a single action column of at least 2 levels for
    /// discrete actions, no column named twice, and a path whose extension
    /// names a format.
    pub fn validate(&self) -> Result<(), LogError> {
        self.validate_columns()?;
        LogFormat::of(&self.path).map(|_| ())
    }

    fn validate_columns(&self) -> Result<(), LogError> {
        let bad = |field, message: &str| Err(LogError::Schema { field, message: message.into() });
        if self.states.is_empty() {
            return bad("states", "name at least one state column");
        }
        if self.actions.is_empty() {
            return bad("actions", "name at least one action column");
        }
        if let Some(n) = self.discrete_actions {
            if n < 2 {
                return bad("discrete_actions", "a discrete control needs at least 2 levels");
            }
            if self.actions.len() != 1 {
                return bad("actions", "discrete actions are one column of levels");
            }
        }
        let mut seen = std::collections::HashSet::new();
        let all = std::iter::once(&self.episode).chain(&self.states).chain(&self.actions).chain(self.timestamp.iter());
        for name in all {
            if !seen.insert(name) {
                return Err(LogError::Schema { field: "states", message: format!("column '{name}' is named twice") });
            }
        }
        Ok(())
    }

    /// Reads and checks the log at `path` (the schema's path resolved by the
    /// caller), in the format its extension says.
    pub fn read(&self, path: &Path) -> Result<Logs, LogError> {
        self.read_as(path, LogFormat::of(&self.path)?)
    }

    /// [`LogSchema::read`] in a given format, whatever the file is named.
    pub fn read_as(&self, path: &Path, format: LogFormat) -> Result<Logs, LogError> {
        self.validate_columns()?;
        let file = path.display().to_string();
        let wanted: Vec<&str> = std::iter::once(self.episode.as_str())
            .chain(self.states.iter().map(String::as_str))
            .chain(self.actions.iter().map(String::as_str))
            .chain(self.timestamp.as_deref())
            .collect();
        let table = match format {
            LogFormat::Csv => read_csv(path, &wanted),
            LogFormat::JsonLines => read_jsonl(path, &wanted),
            LogFormat::Parquet => read_parquet(path, &wanted),
        }
        .map_err(|Problem(message)| LogError::File { file: file.clone(), message })?;
        let missing: Vec<&str> = wanted.iter().copied().filter(|c| !table.columns.contains_key(*c)).collect();
        if !missing.is_empty() {
            return Err(LogError::File {
                file,
                message: format!("missing columns: {} (the file has: {})", missing.join(", "), table.available.join(", ")),
            });
        }
        if table.rows == 0 {
            return Err(LogError::File { file, message: "no rows".into() });
        }
        self.episodes_of(&table, &file)
    }

    fn episodes_of(&self, table: &Table, file: &str) -> Result<Logs, LogError> {
        let cell_error = |row: usize, column: &str, message: String| log_cell_error(file, row, column, message);
        // Widths (numbers per column) are set by the first row.
        let mut widths: HashMap<String, usize> = HashMap::new();
        let mut numbers = Vec::new();
        let mut read_row = |row: usize, columns: &[String], widths: &mut HashMap<String, usize>| -> Result<Vec<f32>, LogError> {
            let mut values = Vec::new();
            for name in columns {
                numbers.clear();
                table.columns[name][row].numbers(&mut numbers).map_err(|Problem(m)| cell_error(row, name, m))?;
                let width = *widths.entry(name.clone()).or_insert(numbers.len());
                if numbers.len() != width {
                    return Err(cell_error(row, name, format!("{} numbers where row 1 has {width} (mismatched dimension)", numbers.len())));
                }
                values.extend(numbers.iter().map(|&x| x as f32));
            }
            Ok(values)
        };

        // (episode id, first row, its (state, action) rows).
        let mut episodes: Vec<(String, usize, Vec<StateAction>)> = Vec::new();
        let mut finished: HashMap<String, usize> = HashMap::new();
        let mut last_time: Option<f64> = None;
        for row in 0..table.rows {
            let id = table.columns[&self.episode][row].episode_key().map_err(|Problem(m)| cell_error(row, &self.episode, m))?;
            let state = read_row(row, &self.states, &mut widths)?;
            let action = read_row(row, &self.actions, &mut widths)?;
            if let Some(n) = self.discrete_actions {
                let a = action[0];
                if a.fract() != 0.0 || a < 0.0 || a as usize >= n {
                    return Err(cell_error(row, &self.actions[0], format!("{a} is not a level 0..{} of the discrete control", n - 1)));
                }
            }
            let continues = episodes.last().is_some_and(|(last, _, _)| *last == id);
            if !continues {
                if let Some((previous, first_row, _)) = episodes.last() {
                    finished.insert(previous.clone(), *first_row);
                }
                if let Some(first_row) = finished.get(&id) {
                    let why = format!(
                        "episode '{id}' resumes here after another began (its rows start at row {}; rows of an episode must be contiguous)",
                        first_row + 1
                    );
                    return Err(cell_error(row, &self.episode, why));
                }
                episodes.push((id, row, Vec::new()));
                last_time = None;
            }
            if let Some(column) = &self.timestamp {
                last_time = Some(next_time(table, column, row, last_time).map_err(|m| cell_error(row, column, m))?);
            }
            episodes.last_mut().expect("pushed above").2.push((state, action));
        }

        let action_dim: usize = self.actions.iter().map(|c| widths[c]).sum();
        let state_dim: usize = self.states.iter().map(|c| widths[c]).sum();
        let action_space = match self.discrete_actions {
            Some(n) => Space::Discrete { n },
            None => Space::vector(vec![f32::NEG_INFINITY; action_dim], vec![f32::INFINITY; action_dim]),
        };
        let segments = episodes
            .into_iter()
            .map(|(id, first_row, rows)| {
                segment_of(rows).ok_or_else(|| {
                    cell_error(
                        first_row,
                        &self.episode,
                        format!("episode '{id}' has one row; an episode needs a step and the state after it"),
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Logs { schema: self.clone(), state_dim, action_space, episodes: segments })
    }
}

fn log_cell_error(file: &str, row: usize, column: &str, message: String) -> LogError {
    LogError::Cell { file: file.into(), row: row + 1, column: column.into(), message }
}

/// The timestamp of `row`, which must be one number later than the
/// episode's `last` one.
fn next_time(table: &Table, column: &str, row: usize, last: Option<f64>) -> Result<f64, String> {
    let mut t = Vec::new();
    table.columns[column][row].numbers(&mut t).map_err(|Problem(m)| m)?;
    if t.len() != 1 {
        return Err("a timestamp is one number".into());
    }
    if last.is_some_and(|last| t[0] <= last) {
        return Err(format!("time {} does not increase within the episode", t[0]));
    }
    Ok(t[0])
}

/// An episode's rows as a segment: each row's state and action a step, the
/// last row's state the final observation; None for a single row.
fn segment_of(rows: Vec<StateAction>) -> Option<Segment> {
    let (steps, last) = rows.split_at_checked(rows.len().checked_sub(1)?)?;
    if steps.is_empty() {
        return None;
    }
    let mut segment = Segment { starts_episode: true, truncated: true, ..Default::default() };
    for (state, action) in steps {
        segment.push_step(state, action, 0.0, 0.0);
    }
    segment.final_observation = last[0].0.clone();
    Some(segment)
}

/// The file formats logs are read from and written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormat {
    /// Comma-separated text with a header row of column names (`.csv`):
    /// cells are trimmed, and hold one value each.
    Csv,
    /// One JSON object per line, its keys the columns (`.jsonl`, `.ndjson`);
    /// blank lines are skipped.
    JsonLines,
    /// Apache Parquet (`.parquet`, `.pq`): the columns are the top-level
    /// fields of the file's schema; written Snappy-compressed.
    Parquet,
}

impl LogFormat {
    /// The format a file name's extension says.
    pub fn of(path: &str) -> Result<Self, LogError> {
        let ext = Path::new(path).extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        match ext.as_str() {
            "csv" => Ok(LogFormat::Csv),
            "jsonl" | "ndjson" => Ok(LogFormat::JsonLines),
            "parquet" | "pq" => Ok(LogFormat::Parquet),
            _ => Err(LogError::Schema {
                field: "path",
                message: format!("'{path}': the extension says the format: .csv, .jsonl, .ndjson or .parquet"),
            }),
        }
    }
}

fn new_table(wanted: &[&str], available: Vec<String>) -> Table {
    let columns = wanted.iter().filter(|w| available.iter().any(|a| a == *w)).map(|w| (w.to_string(), Vec::new())).collect();
    Table { rows: 0, columns, available }
}

fn read_csv(path: &Path, wanted: &[&str]) -> Result<Table, Problem> {
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(|e| format!("cannot read: {e}"))?;
    let header: Vec<String> = reader.headers().map_err(|e| format!("cannot read the header row: {e}"))?.iter().map(String::from).collect();
    let index: Vec<(String, usize)> =
        wanted.iter().filter_map(|w| header.iter().position(|h| h == w).map(|i| (w.to_string(), i))).collect();
    let mut table = new_table(wanted, header);
    for (row, record) in reader.records().enumerate() {
        let record = record.map_err(|e| format!("row {}: not a CSV row: {e}", row + 1))?;
        for (name, i) in &index {
            let cell = record.get(*i).map(|t| Cell::Text(t.to_string())).unwrap_or(Cell::Missing);
            table.columns.get_mut(name).expect("made from wanted").push(cell);
        }
        table.rows += 1;
    }
    Ok(table)
}

fn json_cell(value: &serde_json::Value) -> Cell {
    match value {
        serde_json::Value::Null => Cell::Missing,
        serde_json::Value::Number(n) => n.as_f64().map(Cell::Number).unwrap_or(Cell::Missing),
        serde_json::Value::String(s) => Cell::Text(s.clone()),
        serde_json::Value::Array(items) => Cell::Array(items.iter().map(json_cell).collect()),
        other => Cell::Text(other.to_string()),
    }
}

fn read_jsonl(path: &Path, wanted: &[&str]) -> Result<Table, Problem> {
    use std::io::BufRead;
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read: {e}"))?;
    let mut available: Vec<String> = Vec::new();
    let mut columns: HashMap<String, Vec<Cell>> = wanted.iter().map(|w| (w.to_string(), Vec::new())).collect();
    let mut rows = 0;
    for line in std::io::BufReader::new(file).lines() {
        let line = line.map_err(|e| format!("row {}: {e}", rows + 1))?;
        if line.trim().is_empty() {
            continue;
        }
        let value: serde_json::Value = serde_json::from_str(&line).map_err(|e| format!("row {}: not JSON: {e}", rows + 1))?;
        let serde_json::Value::Object(object) = value else { return Err(format!("row {}: not a JSON object", rows + 1).into()) };
        for key in object.keys() {
            if !available.contains(key) {
                available.push(key.clone());
            }
        }
        for (name, cells) in columns.iter_mut() {
            cells.push(object.get(name).map(json_cell).unwrap_or(Cell::Missing));
        }
        rows += 1;
    }
    // A column is present if any row has it; rows without it are missing cells.
    columns.retain(|name, _| available.contains(name));
    Ok(Table { rows, columns, available })
}

fn parquet_cell(field: &parquet::record::Field) -> Cell {
    use parquet::record::Field;
    match field {
        Field::Null => Cell::Missing,
        Field::Bool(b) => Cell::Number(*b as u8 as f64),
        Field::Byte(x) => Cell::Number(*x as f64),
        Field::Short(x) => Cell::Number(*x as f64),
        Field::Int(x) => Cell::Number(*x as f64),
        Field::Long(x) => Cell::Number(*x as f64),
        Field::UByte(x) => Cell::Number(*x as f64),
        Field::UShort(x) => Cell::Number(*x as f64),
        Field::UInt(x) => Cell::Number(*x as f64),
        Field::ULong(x) => Cell::Number(*x as f64),
        Field::Float(x) => Cell::Number(*x as f64),
        Field::Double(x) => Cell::Number(*x),
        Field::Str(s) => Cell::Text(s.clone()),
        Field::ListInternal(list) => Cell::Array(list.elements().iter().map(parquet_cell).collect()),
        other => Cell::Text(other.to_string()),
    }
}

fn read_parquet(path: &Path, wanted: &[&str]) -> Result<Table, Problem> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read: {e}"))?;
    let reader = SerializedFileReader::new(file).map_err(|e| format!("not a Parquet file: {e}"))?;
    let available: Vec<String> =
        reader.metadata().file_metadata().schema_descr().root_schema().get_fields().iter().map(|f| f.name().to_string()).collect();
    let mut table = new_table(wanted, available);
    let rows = reader.get_row_iter(None).map_err(|e| format!("cannot read rows: {e}"))?;
    for (row, record) in rows.enumerate() {
        let record = record.map_err(|e| format!("row {}: {e}", row + 1))?;
        for (name, field) in record.get_column_iter() {
            if let Some(cells) = table.columns.get_mut(name) {
                cells.push(parquet_cell(field));
            }
        }
        table.rows += 1;
    }
    Ok(table)
}

/// Writes episodes as a log: columns `episode`, `time_s` (seconds since the
/// episode began, `step_seconds` apart), the state columns, the action
/// columns, one number each, in the format `path`'s extension says. Each
/// episode's final state is its last row, its action repeated.
pub fn write(
    path: &Path,
    state_names: &[String],
    action_names: &[String],
    step_seconds: f64,
    episodes: &[Segment],
) -> Result<(), LogError> {
    let file = path.display().to_string();
    let fail = |message: String| LogError::File { file: file.clone(), message };
    let (sd, ad) = (state_names.len(), action_names.len());
    // Column-major: episode ids, times, then one column per name.
    let mut ids: Vec<i64> = Vec::new();
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); 1 + sd + ad];
    for (e, episode) in episodes.iter().enumerate() {
        let steps = episode.len();
        for t in 0..=steps {
            let state = if t < steps { &episode.observations[t * sd..(t + 1) * sd] } else { &episode.final_observation[..] };
            let a = t.min(steps.saturating_sub(1));
            let action = &episode.actions[a * ad..(a + 1) * ad];
            ids.push(e as i64);
            columns[0].push(t as f64 * step_seconds);
            for (k, &x) in state.iter().chain(action).enumerate() {
                columns[1 + k].push(x as f64);
            }
        }
    }
    let names: Vec<&str> =
        ["time_s"].into_iter().chain(state_names.iter().map(String::as_str)).chain(action_names.iter().map(String::as_str)).collect();
    let bytes = match LogFormat::of(&file)? {
        LogFormat::Csv => {
            let mut out = csv::Writer::from_writer(Vec::new());
            let header: Vec<&str> = std::iter::once("episode").chain(names.iter().copied()).collect();
            out.write_record(&header).map_err(|e| fail(e.to_string()))?;
            for r in 0..ids.len() {
                let row: Vec<String> = std::iter::once(ids[r].to_string()).chain(columns.iter().map(|c| c[r].to_string())).collect();
                out.write_record(&row).map_err(|e| fail(e.to_string()))?;
            }
            out.into_inner().map_err(|e| fail(e.to_string()))?
        }
        LogFormat::JsonLines => {
            let mut out = String::new();
            for r in 0..ids.len() {
                let mut object = serde_json::Map::new();
                object.insert("episode".into(), ids[r].into());
                for (name, column) in names.iter().zip(&columns) {
                    object.insert(name.to_string(), column[r].into());
                }
                out.push_str(&serde_json::Value::Object(object).to_string());
                out.push('\n');
            }
            out.into_bytes()
        }
        LogFormat::Parquet => write_parquet(&ids, &names, &columns).map_err(|e| fail(e.to_string()))?,
    };
    crate::write_atomically(path, &bytes).map_err(|e| fail(e.to_string()))
}

fn write_parquet(ids: &[i64], names: &[&str], columns: &[Vec<f64>]) -> parquet::errors::Result<Vec<u8>> {
    use parquet::basic::Compression;
    use parquet::data_type::{DoubleType, Int64Type};
    use parquet::file::properties::WriterProperties;
    use parquet::file::writer::SerializedFileWriter;
    use parquet::schema::parser::parse_message_type;
    use std::sync::Arc;

    let fields: String = names.iter().map(|n| format!("REQUIRED DOUBLE {n}; ")).collect();
    let schema = Arc::new(parse_message_type(&format!("message log {{ REQUIRED INT64 episode; {fields}}}"))?);
    let props = Arc::new(WriterProperties::builder().set_compression(Compression::SNAPPY).build());
    let mut buffer = Vec::new();
    let mut writer = SerializedFileWriter::new(&mut buffer, schema, props)?;
    let mut group = writer.next_row_group()?;
    let mut index = 0;
    while let Some(mut column) = group.next_column()? {
        if index == 0 {
            column.typed::<Int64Type>().write_batch(ids, None, None)?;
        } else {
            column.typed::<DoubleType>().write_batch(&columns[index - 1], None, None)?;
        }
        column.close()?;
        index += 1;
    }
    group.close()?;
    writer.close()?;
    Ok(buffer)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("irl-logs-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    fn schema(path: &Path) -> LogSchema {
        LogSchema {
            path: path.display().to_string(),
            episode: "episode".into(),
            states: vec!["voc".into(), "fan".into()],
            actions: vec!["cmd".into()],
            timestamp: Some("t".into()),
            discrete_actions: Some(5),
        }
    }

    const GOOD: &str = "episode,t,voc,fan,cmd,other\n7,0,100,0,1,x\n7,30,120,1,2,x\n7,60,90,2,2,x\nb,0,50,0,0,y\nb,30,55,0,0,y\n";

    #[test]
    fn csv_rows_become_transitions() {
        let path = temp("good.csv", GOOD);
        let logs = schema(&path).read(&path).unwrap();
        assert_eq!(logs.episodes.len(), 2);
        assert_eq!(logs.num_transitions(), 3);
        let first = &logs.episodes[0];
        assert_eq!(first.observations, vec![100.0, 0.0, 120.0, 1.0]);
        assert_eq!(first.actions, vec![1.0, 2.0]);
        assert_eq!(first.final_observation, vec![90.0, 2.0]);
        assert!(first.truncated && first.starts_episode);
        let demos = logs.to_demos();
        assert_eq!(demos.observation_space, Space::vector(vec![50.0, 0.0], vec![120.0, 2.0]));
        assert_eq!(demos.action_space, Space::Discrete { n: 5 });
        // The demo file format takes them as they are.
        crate::demos::Demos::from_bytes(&demos.to_bytes().unwrap()).unwrap();
    }

    #[test]
    fn the_three_formats_read_the_same_episodes() {
        let path = temp("good.csv", GOOD);
        let logs = schema(&path).read(&path).unwrap();
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        for ext in ["csv", "jsonl", "parquet"] {
            let out = std::env::temp_dir().join(format!("irl-logs-test-{}/written.{ext}", std::process::id()));
            write(&out, &names(&["voc", "fan"]), &names(&["cmd"]), 30.0, &logs.episodes).unwrap();
            let mut s = schema(&out);
            s.timestamp = Some("time_s".into());
            let back = s.read(&out).unwrap();
            assert_eq!(back.episodes, logs.episodes, "{ext}");
        }
    }

    #[test]
    fn jsonl_cells_may_hold_arrays() {
        let path = temp("arrays.jsonl", "{\"episode\": 1, \"s\": [1, 2], \"a\": [0.5]}\n{\"episode\": 1, \"s\": [3, 4], \"a\": [0.25]}\n");
        let s = LogSchema {
            path: "arrays.jsonl".into(),
            episode: "episode".into(),
            states: vec!["s".into()],
            actions: vec!["a".into()],
            timestamp: None,
            discrete_actions: None,
        };
        let logs = s.read(&path).unwrap();
        assert_eq!(logs.state_dim, 2);
        assert_eq!(logs.episodes[0].final_observation, vec![3.0, 4.0]);
        // Continuous actions are bounded by their logged range, so the demo
        // file (JSON metadata, no infinities) holds them.
        let demos = crate::demos::Demos::from_bytes(&logs.to_demos().to_bytes().unwrap()).unwrap();
        assert_eq!(demos.action_space, Space::vector(vec![0.5], vec![0.5]), "the last row's action is unused");
        // A row whose action has another width is refused with row and column.
        let bad =
            temp("bad-width.jsonl", "{\"episode\": 1, \"s\": [1, 2], \"a\": [0.5]}\n{\"episode\": 1, \"s\": [3, 4], \"a\": [0.25, 1]}\n");
        let e = s.read(&bad).unwrap_err().to_string();
        assert!(e.contains("row 2, column 'a'") && e.contains("mismatched dimension"), "{e}");
    }

    #[test]
    fn bad_logs_are_refused_naming_file_row_and_column() {
        let cases = [
            (GOOD.replace("voc,", "vox,"), "missing columns: voc"),
            (GOOD.replace("7,30,120", "7,30,lots"), "row 2, column 'voc': 'lots' is not a number"),
            (GOOD.replace("7,30,120", "7,30,NaN"), "row 2, column 'voc': 'NaN' is not a finite number"),
            (GOOD.replace("7,30,120", "7,30,"), "row 2, column 'voc': empty"),
            (GOOD.replace("b,30,55,0,0,y\n", ""), "row 4, column 'episode': episode 'b' has one row"),
            (GOOD.replace("7,30,120,1,2", "7,30,120,1,7"), "row 2, column 'cmd': 7 is not a level 0..4"),
            (GOOD.replace("7,60,90", "7,20,90"), "row 3, column 't': time 20 does not increase"),
            (format!("{GOOD}7,90,80,2,2,x\n"), "row 6, column 'episode': episode '7' resumes here"),
        ];
        for (text, expected) in cases {
            let path = temp("bad.csv", &text);
            let e = schema(&path).read(&path).unwrap_err().to_string();
            assert!(e.starts_with(&path.display().to_string()), "{e}");
            assert!(e.contains(expected), "expected '{expected}' in: {e}");
        }
        let e = LogSchema { path: "x.xlsx".into(), ..schema(Path::new("x.csv")) }.validate().unwrap_err().to_string();
        assert!(e.starts_with("logs.path"), "{e}");
    }
}
