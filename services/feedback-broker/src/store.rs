//! The SQLite store (rusqlite, bundled SQLite) of the broker: the query set, the labellers,
//! every answer, and the refused requests. WAL journal with `synchronous=FULL`, so an answer
//! whose [`Store::insert_answer`] returned is on disk (the page is acknowledged only after it).
//!
//! Tables:
//! - `meta` (key, value): the query set's parameters (protocol, env, seed, sizes, rule, D).
//! - `queries` (pos, id, protocol, spec): the queries in queue order; `spec` is the
//!   [`QuerySpec`] as JSON (segments: D file, episode, start, length; t for sparse).
//! - `labellers` (id, added_unix_ms).
//! - `answers`: per answer the query id, protocol, labeller, the answer (JSON), every event with
//!   its time since the previous one (JSON `[{"what", "ms"}]`), repeats, skipped, total time,
//!   μ (preferences), reward (sparse), the segment references into D (JSON, file / episode /
//!   start / length, and t), the time of the commit, and `recheck_of`: 0 for a first answer,
//!   else the `seq` of the answer this one re-checks. `UNIQUE(query, labeller, recheck_of)`:
//!   idempotent, the first answer stands ([`Inserted::Duplicate`] returns it) until a re-check
//!   asks for another one.
//! - `rechecks`: each re-check request a reward trainer sent ([`Store::add_recheck`]): the
//!   label doubted (`label` = its `answers.seq`, UNIQUE, so a repeated request is idempotent),
//!   its query and labeller, the request's figures (JSON), when it came, and `answer`, the
//!   `seq` of the re-answer (NULL while pending).
//! - `refused`: each refused request (kind, labeller, query, why, time), for the counts.
//!
//! Every labeller's queue is the whole query set in `pos` order; [`Store::next_for`] is the
//! first pending re-check of that labeller (in arrival order), else the first query the
//! labeller has neither answered nor skipped (resume). [`Store::agreement`] compares the labels
//! of two labellers on the queries both answered (each labeller's newest answer).
//!
//! A store written before re-checks existed (`answers` without `recheck_of`) is migrated when
//! it is opened: `answers` is rebuilt with the new column in one transaction (every row and
//! its `seq` kept), and `rechecks` is created.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use rusqlite::{Connection, OptionalExtension, params};
use serde::{Deserialize, Serialize};

use crate::BrokerError;
use crate::protocol::Protocol;
use crate::queries::QuerySpec;

/// The parameters a query set was made with (a restart must match them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuerySet {
    /// The protocol of every query.
    pub protocol: Protocol,
    /// `cr` or `ocr`.
    pub env: String,
    /// Seed of the draw.
    pub seed: u64,
    /// The selection rule's name.
    pub rule: String,
    /// Sizes, JSON.
    pub sizes: serde_json::Value,
    /// The D directory the segments refer to.
    pub dream_dir: String,
    /// The model hash D was written with, when D says.
    pub model_hash: Option<String>,
}

/// One event of an answer: what was answered and the milliseconds since the previous event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Event {
    /// `left_safe`, `right_safe`, `preference`, `justification`, `label` or `repeat`.
    pub what: String,
    /// Milliseconds since the previous event (the first: since the query was shown).
    pub ms: f64,
}

/// An answer to store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewAnswer {
    /// Query id.
    pub query: String,
    /// The query's protocol.
    pub protocol: Protocol,
    /// Who answered.
    pub labeller: String,
    /// The answer as the API writes it.
    pub answer: serde_json::Value,
    /// The events with their times.
    pub events: Vec<Event>,
    /// Times the clip was repeated.
    pub repeats: u32,
    /// Skipped: no label.
    pub skipped: bool,
    /// Milliseconds from showing the query to the answer.
    pub total_ms: f64,
    /// μ of a preference answer.
    pub mu: Option<f64>,
    /// Reward of a sparse label.
    pub reward: Option<f32>,
    /// The query's segments (references into D) and t.
    pub spec: QuerySpec,
}

/// An answer as stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredAnswer {
    /// Commit order, from 1.
    pub seq: i64,
    /// The answer.
    #[serde(flatten)]
    pub a: NewAnswer,
    /// When it was committed, ms since the Unix epoch.
    pub answered_unix_ms: i64,
    /// The `seq` of the answer this one re-checks (it supersedes it), `None` for a first answer.
    #[serde(default)]
    pub recheck_of: Option<i64>,
}

/// A reward trainer's request to have a label asked again (the store's side of the bus's
/// `LabelRecheck`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecheckRequest {
    /// The label doubted: the `seq` of its answer.
    pub label: i64,
    /// The query it answered.
    pub query: String,
    /// Who answered.
    pub labeller: String,
    /// The answer's μ as the trainer read it.
    pub mu: f32,
    /// Mean of the ensemble's μ̂.
    pub mu_hat_mean: f32,
    /// Standard deviation of the ensemble's μ̂.
    pub mu_hat_std: f32,
    /// τ_mean applied.
    pub tau_mean: f32,
    /// τ_std applied.
    pub tau_std: f32,
    /// Content hash of the reward model that judged.
    pub reward_hash: String,
    /// Where it came from (the bus key).
    pub from: String,
}

/// What [`Store::add_recheck`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum RecheckOutcome {
    /// Stored: the query is at the front of the labeller's queue (`seq` of the request).
    Queued(i64),
    /// This label was asked again already (pending or answered): nothing changed.
    Duplicate,
    /// Not stored: the kind it is counted under (`recheck_malformed`, `recheck_unknown_query`,
    /// `recheck_unknown_label`, `recheck_again`) and why.
    Refused {
        /// The count's kind.
        kind: &'static str,
        /// Why, in words.
        why: String,
    },
}

/// The labeller's next query: its position in the queue, and the label it re-checks when it
/// is a re-check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Next {
    /// 0-based position of the query.
    pub pos: usize,
    /// The label asked again (`seq` of its answer), `None` for a query of the queue.
    pub recheck_of: Option<i64>,
}

/// Re-check requests: received, still to be answered, answered.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct RecheckCounts {
    /// Requests stored.
    pub received: u64,
    /// Waiting for the re-answer.
    pub pending: u64,
    /// Re-answered (the re-answer may be a skip).
    pub answered: u64,
}

/// What [`Store::insert_answer`] did.
#[derive(Debug, Clone, PartialEq)]
pub enum Inserted {
    /// Committed: the answer as stored.
    Stored(Box<StoredAnswer>),
    /// The labeller had answered this query already: this is the first answer, which stands.
    Duplicate(Box<StoredAnswer>),
}

/// A labeller's progress.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Progress {
    /// Answers (not skipped).
    pub answered: u64,
    /// Skipped queries.
    pub skipped: u64,
    /// 1-based position of the next query, `None` when the queue is done.
    pub next: Option<u64>,
    /// Queue length.
    pub total: u64,
    /// Re-checks of this labeller's answers waiting to be answered (served first).
    pub rechecks_pending: u64,
}

/// Agreement over the queries answered (not skipped) by two or more labellers.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Agreement {
    /// Labeller pairs compared (one per query and pair of labellers).
    pub pairs: u64,
    /// Queries with at least two answers.
    pub queries: u64,
    /// Pairs whose μ (sparse: reward) are equal.
    pub agree: u64,
    /// agree / pairs, `None` without pairs.
    pub rate: Option<f64>,
}

/// The broker's SQLite store.
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// The `answers` table (`{name}`: the table's name, `answers` or the migration's copy).
const ANSWERS: &str = "
CREATE TABLE IF NOT EXISTS {name} (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    query TEXT NOT NULL REFERENCES queries(id),
    protocol TEXT NOT NULL,
    labeller TEXT NOT NULL REFERENCES labellers(id),
    answer TEXT NOT NULL,
    events TEXT NOT NULL,
    repeats INTEGER NOT NULL,
    skipped INTEGER NOT NULL,
    total_ms REAL NOT NULL,
    mu REAL,
    reward REAL,
    segments TEXT NOT NULL,
    t INTEGER,
    answered_unix_ms INTEGER NOT NULL,
    recheck_of INTEGER NOT NULL DEFAULT 0,
    UNIQUE (query, labeller, recheck_of)
);
";

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS queries (
    pos INTEGER PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,
    protocol TEXT NOT NULL,
    spec TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS labellers (id TEXT PRIMARY KEY, added_unix_ms INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS refused (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    kind TEXT NOT NULL,
    labeller TEXT,
    query TEXT,
    why TEXT NOT NULL,
    unix_ms INTEGER NOT NULL
);
";

const RECHECKS: &str = "
CREATE TABLE IF NOT EXISTS rechecks (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    label INTEGER NOT NULL UNIQUE REFERENCES answers(seq),
    query TEXT NOT NULL REFERENCES queries(id),
    labeller TEXT NOT NULL REFERENCES labellers(id),
    request TEXT NOT NULL,
    received_unix_ms INTEGER NOT NULL,
    answer INTEGER REFERENCES answers(seq)
);
CREATE INDEX IF NOT EXISTS rechecks_pending ON rechecks (labeller, answer);
";

/// The columns of the `answers` table before re-checks (a store of an older broker).
const ANSWERS_V1_COLS: &str = "seq, query, protocol, labeller, answer, events, repeats, \
    skipped, total_ms, mu, reward, segments, t, answered_unix_ms";

/// Rebuilds an `answers` table without `recheck_of` (an older store) in one transaction:
/// every row and its `seq` are kept, `recheck_of` = 0 (each was a first answer).
fn migrate(conn: &mut Connection) -> rusqlite::Result<bool> {
    let has_answers: i64 = conn.query_row(
        "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = 'answers'",
        [],
        |r| r.get(0),
    )?;
    if has_answers == 0 {
        return Ok(false);
    }
    let has_col: i64 = conn.query_row(
        "SELECT count(*) FROM pragma_table_info('answers') WHERE name = 'recheck_of'",
        [],
        |r| r.get(0),
    )?;
    if has_col > 0 {
        return Ok(false);
    }
    let tx = conn.transaction()?;
    tx.execute_batch(&ANSWERS.replace("{name}", "answers_v2"))?;
    tx.execute_batch(&format!(
        "INSERT INTO answers_v2 ({ANSWERS_V1_COLS}, recheck_of) \
         SELECT {ANSWERS_V1_COLS}, 0 FROM answers ORDER BY seq;\
         DROP TABLE answers;\
         ALTER TABLE answers_v2 RENAME TO answers;"
    ))?;
    tx.commit()?;
    Ok(true)
}

impl Store {
    /// Opens (creating) the store at `path`: WAL, `synchronous=FULL`, foreign keys on.
    pub fn open(path: &Path) -> Result<Store, BrokerError> {
        let err = |e: rusqlite::Error| BrokerError::Store {
            path: path.display().to_string(),
            why: e.to_string(),
        };
        let mut conn = Connection::open(path).map_err(err)?;
        let mode: String = conn
            .query_row("PRAGMA journal_mode=WAL", [], |r| r.get(0))
            .map_err(err)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(BrokerError::Store {
                path: path.display().to_string(),
                why: format!("journal mode is {mode}, WAL was asked for"),
            });
        }
        conn.execute_batch("PRAGMA synchronous=FULL; PRAGMA foreign_keys=ON;")
            .map_err(err)?;
        conn.busy_timeout(std::time::Duration::from_secs(5))
            .map_err(err)?;
        conn.execute_batch(SCHEMA).map_err(err)?;
        if migrate(&mut conn).map_err(err)? {
            tracing::info!(store = %path.display(), "migrated answers: added recheck_of");
        }
        conn.execute_batch(&ANSWERS.replace("{name}", "answers"))
            .map_err(err)?;
        conn.execute_batch(RECHECKS).map_err(err)?;
        Ok(Store {
            conn,
            path: path.to_path_buf(),
        })
    }

    fn err(&self, e: impl std::fmt::Display) -> BrokerError {
        BrokerError::Store {
            path: self.path.display().to_string(),
            why: e.to_string(),
        }
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The `synchronous` setting in force (2 = FULL).
    pub fn synchronous(&self) -> Result<i64, BrokerError> {
        self.conn
            .query_row("PRAGMA synchronous", [], |r| r.get(0))
            .map_err(|e| self.err(e))
    }

    /// A value of the `meta` table.
    pub fn get_meta(&self, key: &str) -> Result<Option<String>, BrokerError> {
        self.conn
            .query_row("SELECT value FROM meta WHERE key = ?1", params![key], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| self.err(e))
    }

    /// Sets a value of the `meta` table (committed).
    pub fn set_meta(&mut self, key: &str, value: &str) -> Result<(), BrokerError> {
        self.conn
            .execute(
                "INSERT INTO meta (key, value) VALUES (?1, ?2) \
                 ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                params![key, value],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// The query set stored, if any.
    pub fn query_set(&self) -> Result<Option<(QuerySet, Vec<QuerySpec>)>, BrokerError> {
        let meta: Option<String> = self
            .conn
            .query_row("SELECT value FROM meta WHERE key = 'query_set'", [], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| self.err(e))?;
        let Some(meta) = meta else {
            return Ok(None);
        };
        let set: QuerySet = serde_json::from_str(&meta).map_err(|e| self.err(e))?;
        let mut st = self
            .conn
            .prepare("SELECT spec FROM queries ORDER BY pos")
            .map_err(|e| self.err(e))?;
        let specs = st
            .query_map([], |r| r.get::<_, String>(0))
            .map_err(|e| self.err(e))?
            .map(|s| {
                let s = s.map_err(|e| self.err(e))?;
                serde_json::from_str::<QuerySpec>(&s).map_err(|e| self.err(e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Some((set, specs)))
    }

    /// Stores a new query set in one transaction. A store holding one already is refused
    /// (resume with the stored set instead: [`Store::query_set`]).
    pub fn init_queries(&mut self, set: &QuerySet, specs: &[QuerySpec]) -> Result<(), BrokerError> {
        let path = self.path.display().to_string();
        let err = |e: rusqlite::Error| BrokerError::Store {
            path: path.clone(),
            why: e.to_string(),
        };
        let tx = self.conn.transaction().map_err(err)?;
        let exists: i64 = tx
            .query_row(
                "SELECT count(*) FROM meta WHERE key = 'query_set'",
                [],
                |r| r.get(0),
            )
            .map_err(err)?;
        if exists > 0 {
            return Err(BrokerError::Store {
                path,
                why: "holds a query set already".into(),
            });
        }
        let meta = serde_json::to_string(set).map_err(|e| BrokerError::Store {
            path: path.clone(),
            why: e.to_string(),
        })?;
        tx.execute(
            "INSERT INTO meta (key, value) VALUES ('query_set', ?1)",
            params![meta],
        )
        .map_err(err)?;
        {
            let mut st = tx
                .prepare("INSERT INTO queries (pos, id, protocol, spec) VALUES (?1, ?2, ?3, ?4)")
                .map_err(err)?;
            for (i, q) in specs.iter().enumerate() {
                let spec = serde_json::to_string(q).map_err(|e| BrokerError::Store {
                    path: path.clone(),
                    why: e.to_string(),
                })?;
                st.execute(params![i as i64, q.id, q.protocol.name(), spec])
                    .map_err(err)?;
            }
        }
        tx.commit().map_err(err)
    }

    /// Adds a labeller (known ones are kept).
    pub fn add_labeller(&mut self, id: &str) -> Result<(), BrokerError> {
        self.conn
            .execute(
                "INSERT OR IGNORE INTO labellers (id, added_unix_ms) VALUES (?1, ?2)",
                params![id, now_ms()],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Every labeller, by id.
    pub fn labellers(&self) -> Result<Vec<String>, BrokerError> {
        let mut st = self
            .conn
            .prepare("SELECT id FROM labellers ORDER BY id")
            .map_err(|e| self.err(e))?;
        let v = st
            .query_map([], |r| r.get::<_, String>(0))
            .map_err(|e| self.err(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.err(e))?;
        Ok(v)
    }

    /// The 0-based position of the labeller's next query: its first pending re-check, else
    /// the first query it has neither answered nor skipped; `None` when its queue is done.
    pub fn next_for(&self, labeller: &str) -> Result<Option<usize>, BrokerError> {
        Ok(self.next_item(labeller)?.map(|n| n.pos))
    }

    /// The labeller's next query and whether it is a re-check: the oldest pending re-check of
    /// its answers comes before the queue's next query.
    pub fn next_item(&self, labeller: &str) -> Result<Option<Next>, BrokerError> {
        if let Some((pos, label)) = self.pending_recheck(labeller, None)? {
            return Ok(Some(Next {
                pos,
                recheck_of: Some(label),
            }));
        }
        let pos: Option<i64> = self
            .conn
            .query_row(
                "SELECT q.pos FROM queries q WHERE NOT EXISTS \
                 (SELECT 1 FROM answers a WHERE a.query = q.id AND a.labeller = ?1) \
                 ORDER BY q.pos LIMIT 1",
                params![labeller],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.err(e))?;
        Ok(pos.map(|p| Next {
            pos: p as usize,
            recheck_of: None,
        }))
    }

    /// The oldest pending re-check of `labeller` (of `query` only, when given): the query's
    /// position and the label asked again.
    fn pending_recheck(
        &self,
        labeller: &str,
        query: Option<&str>,
    ) -> Result<Option<(usize, i64)>, BrokerError> {
        self.conn
            .query_row(
                "SELECT q.pos, r.label FROM rechecks r JOIN queries q ON q.id = r.query \
                 WHERE r.labeller = ?1 AND r.answer IS NULL AND (?2 IS NULL OR r.query = ?2) \
                 ORDER BY r.seq LIMIT 1",
                params![labeller, query],
                |r| Ok((r.get::<_, i64>(0)? as usize, r.get::<_, i64>(1)?)),
            )
            .optional()
            .map_err(|e| self.err(e))
    }

    /// Commits an answer (one transaction, durable when this returns). A second answer of
    /// the same labeller to the same query is not stored (the newest stored answer is
    /// returned), unless a re-check of its answer is pending: then it is stored as the
    /// re-answer (`recheck_of` = the label doubted) and the re-check is closed, in the same
    /// transaction.
    pub fn insert_answer(&mut self, a: &NewAnswer) -> Result<Inserted, BrokerError> {
        let mut recheck_of = None;
        if let Some(first) = self.answer_of(&a.query, &a.labeller)? {
            match self.pending_recheck(&a.labeller, Some(&a.query))? {
                Some((_, label)) => recheck_of = Some(label),
                None => return Ok(Inserted::Duplicate(Box::new(first))),
            }
        }
        let events = serde_json::to_string(&a.events).map_err(|e| self.err(e))?;
        let segments = serde_json::to_string(&a.spec.segments).map_err(|e| self.err(e))?;
        let answered_unix_ms = now_ms();
        let path = self.path.display().to_string();
        let err = |e: rusqlite::Error| BrokerError::Store {
            path: path.clone(),
            why: e.to_string(),
        };
        let tx = self.conn.transaction().map_err(err)?;
        let n = tx
            .execute(
                "INSERT OR IGNORE INTO answers (query, protocol, labeller, answer, events, \
                 repeats, skipped, total_ms, mu, reward, segments, t, answered_unix_ms, \
                 recheck_of) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
                params![
                    a.query,
                    a.protocol.name(),
                    a.labeller,
                    a.answer.to_string(),
                    events,
                    a.repeats,
                    a.skipped,
                    a.total_ms,
                    a.mu,
                    a.reward.map(f64::from),
                    segments,
                    a.spec.t.map(|t| t as i64),
                    answered_unix_ms,
                    recheck_of.unwrap_or(0),
                ],
            )
            .map_err(err)?;
        let seq = tx.last_insert_rowid();
        if n > 0
            && let Some(label) = recheck_of
        {
            tx.execute(
                "UPDATE rechecks SET answer = ?1 WHERE label = ?2 AND answer IS NULL",
                params![seq, label],
            )
            .map_err(err)?;
        }
        tx.commit().map_err(err)?;
        if n == 0 {
            // Another connection answered between the check and the insert.
            if let Some(first) = self.answer_of(&a.query, &a.labeller)? {
                return Ok(Inserted::Duplicate(Box::new(first)));
            }
        }
        Ok(Inserted::Stored(Box::new(StoredAnswer {
            seq,
            a: a.clone(),
            answered_unix_ms,
            recheck_of,
        })))
    }

    /// Stores a reward trainer's request to ask `r.label` again (durable when this returns).
    /// The label must be a committed, not skipped, first answer of `r.query` by `r.labeller`;
    /// the paper asks a doubted answer again once, so a re-answer is not asked again
    /// (`recheck_again`) and a second request for the same label changes nothing
    /// ([`RecheckOutcome::Duplicate`]).
    pub fn add_recheck(&mut self, r: &RecheckRequest) -> Result<RecheckOutcome, BrokerError> {
        let refused = |kind: &'static str, why: String| Ok(RecheckOutcome::Refused { kind, why });
        if r.label <= 0 || r.query.trim().is_empty() {
            return refused(
                "recheck_malformed",
                format!(
                    "label_id {} and query_id {:?}: a label id from 1 and a query id are needed",
                    r.label, r.query
                ),
            );
        }
        let known: i64 = self
            .conn
            .query_row(
                "SELECT count(*) FROM queries WHERE id = ?1",
                params![r.query],
                |x| x.get(0),
            )
            .map_err(|e| self.err(e))?;
        if known == 0 {
            return refused(
                "recheck_unknown_query",
                format!("label {}: unknown query {:?}", r.label, r.query),
            );
        }
        let row: Option<(String, String, bool, i64)> = self
            .conn
            .query_row(
                "SELECT query, labeller, skipped, recheck_of FROM answers WHERE seq = ?1",
                params![r.label],
                |x| Ok((x.get(0)?, x.get(1)?, x.get(2)?, x.get(3)?)),
            )
            .optional()
            .map_err(|e| self.err(e))?;
        let Some((query, labeller, skipped, recheck_of)) = row else {
            return refused(
                "recheck_unknown_label",
                format!("no committed label {} (query {})", r.label, r.query),
            );
        };
        if query != r.query || labeller != r.labeller {
            return refused(
                "recheck_unknown_label",
                format!(
                    "label {} answers {query} by {labeller}, the re-check names {} by {}",
                    r.label, r.query, r.labeller
                ),
            );
        }
        if skipped {
            return refused(
                "recheck_unknown_label",
                format!("label {} is a skip (no label was published)", r.label),
            );
        }
        if recheck_of != 0 {
            return refused(
                "recheck_again",
                format!(
                    "label {} is the re-answer of label {recheck_of}: a doubted answer is asked \
                     again once",
                    r.label
                ),
            );
        }
        let request = serde_json::to_string(r).map_err(|e| self.err(e))?;
        let n = self
            .conn
            .execute(
                "INSERT OR IGNORE INTO rechecks (label, query, labeller, request, \
                 received_unix_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![r.label, r.query, r.labeller, request, now_ms()],
            )
            .map_err(|e| self.err(e))?;
        if n == 0 {
            return Ok(RecheckOutcome::Duplicate);
        }
        Ok(RecheckOutcome::Queued(self.conn.last_insert_rowid()))
    }

    /// Re-check requests received, pending and answered.
    pub fn recheck_counts(&self) -> Result<RecheckCounts, BrokerError> {
        let (received, pending): (i64, i64) = self
            .conn
            .query_row(
                "SELECT count(*), coalesce(sum(answer IS NULL), 0) FROM rechecks",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(|e| self.err(e))?;
        Ok(RecheckCounts {
            received: received as u64,
            pending: pending as u64,
            answered: (received - pending) as u64,
        })
    }

    fn row_to_answer(
        &self,
        r: &rusqlite::Row<'_>,
        specs: &BTreeMap<String, QuerySpec>,
    ) -> rusqlite::Result<Result<StoredAnswer, BrokerError>> {
        let seq: i64 = r.get(0)?;
        let query: String = r.get(1)?;
        let protocol: String = r.get(2)?;
        let labeller: String = r.get(3)?;
        let answer: String = r.get(4)?;
        let events: String = r.get(5)?;
        let repeats: u32 = r.get(6)?;
        let skipped: bool = r.get(7)?;
        let total_ms: f64 = r.get(8)?;
        let mu: Option<f64> = r.get(9)?;
        let reward: Option<f64> = r.get(10)?;
        let answered_unix_ms: i64 = r.get(11)?;
        let recheck_of: i64 = r.get(12)?;
        let build = || -> Result<StoredAnswer, BrokerError> {
            let protocol = Protocol::from_name(&protocol)
                .ok_or_else(|| self.err(format!("unknown protocol {protocol:?} in answers")))?;
            let spec = specs
                .get(&query)
                .cloned()
                .ok_or_else(|| self.err(format!("answer to unknown query {query}")))?;
            Ok(StoredAnswer {
                seq,
                a: NewAnswer {
                    query,
                    protocol,
                    labeller,
                    answer: serde_json::from_str(&answer).map_err(|e| self.err(e))?,
                    events: serde_json::from_str(&events).map_err(|e| self.err(e))?,
                    repeats,
                    skipped,
                    total_ms,
                    mu,
                    reward: reward.map(|x| x as f32),
                    spec,
                },
                answered_unix_ms,
                recheck_of: (recheck_of != 0).then_some(recheck_of),
            })
        };
        Ok(build())
    }

    const COLS: &'static str = "seq, query, protocol, labeller, answer, events, repeats, \
                                skipped, total_ms, mu, reward, answered_unix_ms, recheck_of";

    fn specs(&self) -> Result<BTreeMap<String, QuerySpec>, BrokerError> {
        Ok(self
            .query_set()?
            .map(|(_, v)| v.into_iter().map(|q| (q.id.clone(), q)).collect())
            .unwrap_or_default())
    }

    fn select(
        &self,
        tail: &str,
        p: &[&dyn rusqlite::ToSql],
    ) -> Result<Vec<StoredAnswer>, BrokerError> {
        let specs = self.specs()?;
        let sql = format!("SELECT {} FROM answers {tail}", Self::COLS);
        let mut st = self.conn.prepare(&sql).map_err(|e| self.err(e))?;
        let rows = st
            .query_map(p, |r| self.row_to_answer(r, &specs))
            .map_err(|e| self.err(e))?;
        let mut out = Vec::new();
        for r in rows {
            out.push(r.map_err(|e| self.err(e))??);
        }
        Ok(out)
    }

    /// The stored answer of `labeller` to `query` (the newest: a re-answer supersedes the
    /// answer it re-checks).
    pub fn answer_of(
        &self,
        query: &str,
        labeller: &str,
    ) -> Result<Option<StoredAnswer>, BrokerError> {
        let has: Option<i64> = self
            .conn
            .query_row(
                "SELECT seq FROM answers WHERE query = ?1 AND labeller = ?2 \
                 ORDER BY seq DESC LIMIT 1",
                params![query, labeller],
                |r| r.get(0),
            )
            .optional()
            .map_err(|e| self.err(e))?;
        let Some(seq) = has else {
            return Ok(None);
        };
        Ok(self.select("WHERE seq = ?1", &[&seq])?.into_iter().next())
    }

    /// Every answer with a sequence number above `after`, in commit order.
    pub fn answers_after(&self, after: i64) -> Result<Vec<StoredAnswer>, BrokerError> {
        self.select("WHERE seq > ?1 ORDER BY seq", &[&after])
    }

    /// Every answer, in commit order.
    pub fn answers(&self) -> Result<Vec<StoredAnswer>, BrokerError> {
        self.answers_after(0)
    }

    /// Records a refused request (kind: `malformed`, `unknown_query`, `duplicate`, …).
    pub fn record_refused(
        &mut self,
        kind: &str,
        labeller: Option<&str>,
        query: Option<&str>,
        why: &str,
    ) -> Result<(), BrokerError> {
        self.conn
            .execute(
                "INSERT INTO refused (kind, labeller, query, why, unix_ms) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![kind, labeller, query, why, now_ms()],
            )
            .map_err(|e| self.err(e))?;
        Ok(())
    }

    /// Refused requests by kind.
    pub fn refused_counts(&self) -> Result<BTreeMap<String, u64>, BrokerError> {
        let mut st = self
            .conn
            .prepare("SELECT kind, count(*) FROM refused GROUP BY kind")
            .map_err(|e| self.err(e))?;
        let v = st
            .query_map([], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)? as u64))
            })
            .map_err(|e| self.err(e))?
            .collect::<Result<BTreeMap<_, _>, _>>()
            .map_err(|e| self.err(e))?;
        Ok(v)
    }

    /// Queries, and queries with at least one stored (non-skipped) answer.
    pub fn counts(&self) -> Result<(u64, u64), BrokerError> {
        let q: i64 = self
            .conn
            .query_row("SELECT count(*) FROM queries", [], |r| r.get(0))
            .map_err(|e| self.err(e))?;
        let a: i64 = self
            .conn
            .query_row(
                "SELECT count(DISTINCT query) FROM answers WHERE skipped = 0",
                [],
                |r| r.get(0),
            )
            .map_err(|e| self.err(e))?;
        Ok((q as u64, a as u64))
    }

    /// Every labeller's progress.
    pub fn progress(&self) -> Result<BTreeMap<String, Progress>, BrokerError> {
        let (total, _) = self.counts()?;
        let mut out = BTreeMap::new();
        for l in self.labellers()? {
            let (answered, skipped): (i64, i64) = self
                .conn
                .query_row(
                    "SELECT coalesce(sum(skipped = 0), 0), coalesce(sum(skipped = 1), 0) \
                     FROM answers WHERE labeller = ?1 AND recheck_of = 0",
                    params![l],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .map_err(|e| self.err(e))?;
            let next = self.next_for(&l)?.map(|p| p as u64 + 1);
            let pending: i64 = self
                .conn
                .query_row(
                    "SELECT count(*) FROM rechecks WHERE labeller = ?1 AND answer IS NULL",
                    params![l],
                    |r| r.get(0),
                )
                .map_err(|e| self.err(e))?;
            out.insert(
                l,
                Progress {
                    answered: answered as u64,
                    skipped: skipped as u64,
                    next,
                    total,
                    rechecks_pending: pending as u64,
                },
            );
        }
        Ok(out)
    }

    /// Agreement between labellers on the queries two or more answered (not skipped): per
    /// query, every pair of labellers, equal when their μ (or sparse reward) are equal. An
    /// answer superseded by its re-check's answer is left out (each labeller's newest counts).
    pub fn agreement(&self) -> Result<Agreement, BrokerError> {
        let mut st = self
            .conn
            .prepare(
                "SELECT query, coalesce(mu, reward) FROM answers a WHERE skipped = 0 \
                 AND NOT EXISTS (SELECT 1 FROM answers b WHERE b.recheck_of = a.seq) \
                 ORDER BY query",
            )
            .map_err(|e| self.err(e))?;
        let rows = st
            .query_map([], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, Option<f64>>(1)?))
            })
            .map_err(|e| self.err(e))?
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| self.err(e))?;
        let mut by_query: BTreeMap<String, Vec<Option<f64>>> = BTreeMap::new();
        for (q, v) in rows {
            by_query.entry(q).or_default().push(v);
        }
        let mut a = Agreement::default();
        for vs in by_query.values().filter(|v| v.len() >= 2) {
            a.queries += 1;
            for i in 0..vs.len() {
                for j in i + 1..vs.len() {
                    a.pairs += 1;
                    if let (Some(x), Some(y)) = (vs[i], vs[j])
                        && (x - y).abs() < 1e-9
                    {
                        a.agree += 1;
                    }
                }
            }
        }
        a.rate = (a.pairs > 0).then(|| a.agree as f64 / a.pairs as f64);
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::queries::Segment;
    use serde_json::json;

    fn spec(i: usize) -> QuerySpec {
        let seg = |s| Segment {
            file: "dream-00000.mcap".into(),
            episode: 0,
            start: s,
            len: 20,
        };
        QuerySpec {
            id: format!("q{i:06}"),
            protocol: Protocol::Drope,
            segments: vec![seg(i), seg(i + 1)],
            t: None,
            actions: Vec::new(),
        }
    }

    fn set() -> QuerySet {
        QuerySet {
            protocol: Protocol::Drope,
            env: "cr".into(),
            seed: 0,
            rule: "uniform".into(),
            sizes: json!({}),
            dream_dir: "d".into(),
            model_hash: None,
        }
    }

    fn answer(q: &QuerySpec, l: &str, mu: Option<f64>) -> NewAnswer {
        NewAnswer {
            query: q.id.clone(),
            protocol: q.protocol,
            labeller: l.into(),
            answer: json!({"preference": "left"}),
            events: vec![Event {
                what: "preference".into(),
                ms: 1234.0,
            }],
            repeats: 2,
            skipped: mu.is_none(),
            total_ms: 1500.0,
            mu,
            reward: None,
            spec: q.clone(),
        }
    }

    #[test]
    fn answers_are_idempotent_resume_and_survive_reopening() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("s.sqlite");
        let specs: Vec<QuerySpec> = (0..5).map(spec).collect();
        {
            let mut s = Store::open(&path).expect("open");
            assert_eq!(s.synchronous().expect("pragma"), 2, "synchronous=FULL");
            s.init_queries(&set(), &specs).expect("init");
            assert!(
                s.init_queries(&set(), &specs).is_err(),
                "one query set per store"
            );
            s.add_labeller("a").expect("add");
            s.add_labeller("b").expect("add");
            assert_eq!(s.next_for("a").expect("next"), Some(0));
            assert!(matches!(
                s.insert_answer(&answer(&specs[0], "a", Some(1.0)))
                    .expect("insert"),
                Inserted::Stored(x) if x.seq == 1
            ));
            // The second answer is not stored; the first comes back.
            match s
                .insert_answer(&answer(&specs[0], "a", Some(0.0)))
                .expect("insert")
            {
                Inserted::Duplicate(first) => assert_eq!(first.a.mu, Some(1.0)),
                other => panic!("{other:?}"),
            }
            s.insert_answer(&answer(&specs[1], "a", None))
                .expect("skip");
            assert_eq!(s.next_for("a").expect("next"), Some(2));
            assert_eq!(s.next_for("b").expect("next"), Some(0));
            // An unknown labeller or query is refused by the database too.
            assert!(
                s.insert_answer(&answer(&specs[2], "nobody", Some(1.0)))
                    .is_err()
            );
        }
        let s = Store::open(&path).expect("reopen");
        let (set2, specs2) = s.query_set().expect("read").expect("a set");
        assert_eq!(set2, set());
        assert_eq!(specs2, specs);
        let all = s.answers().expect("answers");
        assert_eq!(all.len(), 2);
        assert_eq!(all[0].a.events[0].ms, 1234.0);
        assert_eq!(all[0].a.repeats, 2);
        assert_eq!(all[0].a.spec.segments[0].start, 0);
        assert!(all[1].a.skipped);
        let p = s.progress().expect("progress");
        assert_eq!(p["a"].answered, 1);
        assert_eq!(p["a"].skipped, 1);
        assert_eq!(p["a"].next, Some(3));
        assert_eq!(p["b"].next, Some(1));
        assert_eq!(s.counts().expect("counts"), (5, 1));
    }

    #[test]
    fn agreement_of_two_labellers() {
        let dir = tempfile::tempdir().expect("tmp");
        let mut s = Store::open(&dir.path().join("s.sqlite")).expect("open");
        let specs: Vec<QuerySpec> = (0..4).map(spec).collect();
        s.init_queries(&set(), &specs).expect("init");
        s.add_labeller("a").expect("add");
        s.add_labeller("b").expect("add");
        for (i, (x, y)) in [(1.0, 1.0), (0.5, 0.0), (0.0, 0.0)].into_iter().enumerate() {
            s.insert_answer(&answer(&specs[i], "a", Some(x)))
                .expect("a");
            s.insert_answer(&answer(&specs[i], "b", Some(y)))
                .expect("b");
        }
        s.insert_answer(&answer(&specs[3], "a", Some(1.0)))
            .expect("a only");
        let a = s.agreement().expect("agreement");
        assert_eq!((a.queries, a.pairs, a.agree), (3, 3, 2));
        assert!((a.rate.unwrap_or(0.0) - 2.0 / 3.0).abs() < 1e-12);
        s.record_refused("duplicate", Some("a"), Some("q000000"), "second answer")
            .expect("refused");
        assert_eq!(s.refused_counts().expect("counts")["duplicate"], 1);
    }

    fn recheck(label: i64, q: &QuerySpec, l: &str) -> RecheckRequest {
        RecheckRequest {
            label,
            query: q.id.clone(),
            labeller: l.into(),
            mu: 1.0,
            mu_hat_mean: 0.1,
            mu_hat_std: 0.05,
            tau_mean: 0.5,
            tau_std: 0.2,
            reward_hash: "h".into(),
            from: "dropj/g/reward-trainer/rt0/recheck".into(),
        }
    }

    #[test]
    fn rechecks_come_first_once_and_survive_reopening() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("s.sqlite");
        let specs: Vec<QuerySpec> = (0..5).map(spec).collect();
        {
            let mut s = Store::open(&path).expect("open");
            s.init_queries(&set(), &specs).expect("init");
            s.add_labeller("a").expect("add");
            s.add_labeller("b").expect("add");
            for (i, mu) in [Some(1.0), None, Some(0.0)].into_iter().enumerate() {
                s.insert_answer(&answer(&specs[i], "a", mu)).expect("a");
            }
            s.insert_answer(&answer(&specs[0], "b", Some(1.0)))
                .expect("b");
            assert_eq!(s.next_for("a").expect("next"), Some(3));
            // Refused: unknown query, unknown label, a label of another query or labeller, a
            // skip; none of them is stored.
            let mut bad = recheck(1, &specs[0], "a");
            bad.query = "q999999".into();
            let kind = |o: RecheckOutcome| match o {
                RecheckOutcome::Refused { kind, .. } => kind,
                other => panic!("{other:?}"),
            };
            assert_eq!(
                kind(s.add_recheck(&bad).expect("r")),
                "recheck_unknown_query"
            );
            for r in [
                recheck(99, &specs[0], "a"),
                recheck(1, &specs[2], "a"),
                recheck(1, &specs[0], "b"),
                recheck(2, &specs[1], "a"),
            ] {
                assert_eq!(kind(s.add_recheck(&r).expect("r")), "recheck_unknown_label");
            }
            assert_eq!(
                kind(s.add_recheck(&recheck(0, &specs[0], "a")).expect("r")),
                "recheck_malformed"
            );
            assert_eq!(s.recheck_counts().expect("c").received, 0);
            // Label 3 (a's answer to q2) and then label 1 (q0) are doubted: both come before
            // the queue's next query, in arrival order; a repeat changes nothing.
            assert!(matches!(
                s.add_recheck(&recheck(3, &specs[2], "a")).expect("r"),
                RecheckOutcome::Queued(_)
            ));
            assert!(matches!(
                s.add_recheck(&recheck(1, &specs[0], "a")).expect("r"),
                RecheckOutcome::Queued(_)
            ));
            assert_eq!(
                s.add_recheck(&recheck(3, &specs[2], "a")).expect("r"),
                RecheckOutcome::Duplicate
            );
            assert_eq!(
                s.next_item("a").expect("next"),
                Some(Next {
                    pos: 2,
                    recheck_of: Some(3)
                })
            );
            assert_eq!(
                s.next_for("b").expect("next"),
                Some(1),
                "b's queue unchanged"
            );
            assert_eq!(s.progress().expect("p")["a"].rechecks_pending, 2);
        }
        // Reopened: still pending, in the same order.
        let mut s = Store::open(&path).expect("reopen");
        assert_eq!(
            s.recheck_counts().expect("c"),
            RecheckCounts {
                received: 2,
                pending: 2,
                answered: 0
            }
        );
        assert_eq!(
            s.next_item("a").expect("n").map(|n| n.recheck_of),
            Some(Some(3))
        );
        // The re-answer is a new answer that references the label it re-checks.
        let re = match s
            .insert_answer(&answer(&specs[2], "a", Some(1.0)))
            .expect("re-answer")
        {
            Inserted::Stored(x) => x,
            other => panic!("{other:?}"),
        };
        assert_eq!((re.seq, re.recheck_of), (5, Some(3)));
        assert_eq!(
            s.next_item("a").expect("n"),
            Some(Next {
                pos: 0,
                recheck_of: Some(1)
            })
        );
        // Once: a third answer is a duplicate (the re-answer stands), a repeated request for
        // the label changes nothing, and the re-answer itself is not asked again.
        match s
            .insert_answer(&answer(&specs[2], "a", Some(0.0)))
            .expect("third")
        {
            Inserted::Duplicate(x) => assert_eq!(x.seq, 5),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            s.add_recheck(&recheck(3, &specs[2], "a")).expect("r"),
            RecheckOutcome::Duplicate
        );
        assert!(matches!(
            s.add_recheck(&recheck(5, &specs[2], "a")).expect("r"),
            RecheckOutcome::Refused {
                kind: "recheck_again",
                ..
            }
        ));
        // Skipping the re-check closes it too.
        s.insert_answer(&answer(&specs[0], "a", None))
            .expect("skip");
        assert_eq!(
            s.next_item("a").expect("n"),
            Some(Next {
                pos: 3,
                recheck_of: None
            })
        );
        drop(s);
        let s = Store::open(&path).expect("reopen");
        let all = s.answers().expect("answers");
        let refs: Vec<(i64, Option<i64>)> = all.iter().map(|a| (a.seq, a.recheck_of)).collect();
        assert_eq!(
            refs,
            vec![
                (1, None),
                (2, None),
                (3, None),
                (4, None),
                (5, Some(3)),
                (6, Some(1))
            ]
        );
        assert_eq!(
            s.recheck_counts().expect("c"),
            RecheckCounts {
                received: 2,
                pending: 0,
                answered: 2
            }
        );
        let p = s.progress().expect("p");
        assert_eq!(
            (p["a"].answered, p["a"].skipped, p["a"].rechecks_pending),
            (2, 1, 0)
        );
        // Agreement uses each labeller's newest answer: a's q0 is now a skip, so no pair.
        assert_eq!(s.agreement().expect("a").pairs, 0);
    }

    #[test]
    fn a_store_written_before_rechecks_opens_and_keeps_its_answers() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("old.sqlite");
        let specs: Vec<QuerySpec> = (0..3).map(spec).collect();
        {
            // The schema of the broker before re-checks, with one answer.
            let c = Connection::open(&path).expect("open");
            c.execute_batch(
                "PRAGMA journal_mode=WAL;
                 CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
                 CREATE TABLE queries (pos INTEGER PRIMARY KEY, id TEXT NOT NULL UNIQUE,
                     protocol TEXT NOT NULL, spec TEXT NOT NULL);
                 CREATE TABLE labellers (id TEXT PRIMARY KEY, added_unix_ms INTEGER NOT NULL);
                 CREATE TABLE answers (seq INTEGER PRIMARY KEY AUTOINCREMENT,
                     query TEXT NOT NULL REFERENCES queries(id), protocol TEXT NOT NULL,
                     labeller TEXT NOT NULL REFERENCES labellers(id), answer TEXT NOT NULL,
                     events TEXT NOT NULL, repeats INTEGER NOT NULL, skipped INTEGER NOT NULL,
                     total_ms REAL NOT NULL, mu REAL, reward REAL, segments TEXT NOT NULL,
                     t INTEGER, answered_unix_ms INTEGER NOT NULL, UNIQUE (query, labeller));
                 CREATE TABLE refused (seq INTEGER PRIMARY KEY AUTOINCREMENT, kind TEXT NOT NULL,
                     labeller TEXT, query TEXT, why TEXT NOT NULL, unix_ms INTEGER NOT NULL);",
            )
            .expect("old schema");
            c.execute(
                "INSERT INTO meta (key, value) VALUES ('query_set', ?1)",
                params![serde_json::to_string(&set()).expect("json")],
            )
            .expect("meta");
            for (i, q) in specs.iter().enumerate() {
                c.execute(
                    "INSERT INTO queries (pos, id, protocol, spec) VALUES (?1, ?2, 'drope', ?3)",
                    params![i as i64, q.id, serde_json::to_string(q).expect("json")],
                )
                .expect("query");
            }
            c.execute("INSERT INTO labellers VALUES ('a', 0)", [])
                .expect("labeller");
            c.execute(
                "INSERT INTO answers (seq, query, protocol, labeller, answer, events, repeats, \
                 skipped, total_ms, mu, segments, answered_unix_ms) VALUES \
                 (7, 'q000000', 'drope', 'a', '{\"preference\":\"left\"}', '[]', 0, 0, 1.0, 1.0, \
                 '[]', 1)",
                [],
            )
            .expect("answer");
        }
        let mut s = Store::open(&path).expect("an old store opens");
        let all = s.answers().expect("answers");
        assert_eq!(all.len(), 1);
        assert_eq!(
            (all[0].seq, all[0].recheck_of, all[0].a.mu),
            (7, None, Some(1.0))
        );
        assert_eq!(s.next_for("a").expect("next"), Some(1));
        // New answers continue the sequence; the old answer can be re-checked and re-answered.
        match s
            .insert_answer(&answer(&specs[1], "a", Some(0.0)))
            .expect("new")
        {
            Inserted::Stored(x) => assert_eq!(x.seq, 8),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            s.add_recheck(&recheck(7, &specs[0], "a")).expect("r"),
            RecheckOutcome::Queued(_)
        ));
        assert_eq!(s.next_for("a").expect("next"), Some(0));
        match s
            .insert_answer(&answer(&specs[0], "a", Some(0.5)))
            .expect("re")
        {
            Inserted::Stored(x) => assert_eq!((x.seq, x.recheck_of), (9, Some(7))),
            other => panic!("{other:?}"),
        }
        drop(s);
        // Opening again does not migrate again.
        let s = Store::open(&path).expect("reopen");
        assert_eq!(s.answers().expect("answers").len(), 3);
    }
}
