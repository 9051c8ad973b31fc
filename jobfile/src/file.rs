//! The TOML of a job file, read in two steps: the `algo` key says which
//! kind of job it is, and that kind takes the tables it reads and refuses
//! the rest (a `[gcl]` table in a GAIL job is a mistake worth naming, not a
//! table to ignore). Written back with every default filled in, in the
//! order a person would write it.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::policy::{Method, OffPolicy, OffPolicyReward, Online, Optimizer, OptimizerKind, PolicySpec, Reward};
use crate::tables::{DemosConfig, EnvSpec, EvalConfig, LearnerConfig, PolicyConfig, RolloutConfig};
use crate::{AlgoKind, JobKind, JobSpec, SpecError};

pub(crate) fn parse(text: &str) -> Result<JobSpec, SpecError> {
    let mut table: Table = text.parse().map_err(|e: toml::de::Error| SpecError::new("(file)", e.to_string().trim().to_string()))?;
    let algo = take_algo(&mut table)?;
    let name = take::<String>(&mut table, "name")?.unwrap_or_default();
    let seed = take::<u64>(&mut table, "seed")?.unwrap_or(0);
    refuse_foreign_tables(algo, &table)?;
    refuse_unknown_keys(algo, &table)?;
    let kind = match algo {
        AlgoKind::Maxent => JobKind::Maxent(deserialize_at(Value::Table(table), "")?),
        AlgoKind::Dynamics => JobKind::Dynamics(deserialize_at(Value::Table(table), "")?),
        _ => JobKind::Policy(parse_policy(algo, table)?),
    };
    Ok(JobSpec { name, seed, kind })
}

fn take_algo(table: &mut Table) -> Result<AlgoKind, SpecError> {
    let names = AlgoKind::ALL.map(AlgoKind::name).join(", ");
    let value = table
        .remove("algo")
        .ok_or_else(|| SpecError::new("algo", format!("missing: say what to learn, e.g. algo = \"gail\" (one of {names})")))?;
    let Value::String(name) = value else {
        return Err(SpecError::new("algo", format!("must be a string, one of {names}")));
    };
    if name == "ppo" {
        // Before 0.2, "ppo" meant RL on the true reward with any optimizer.
        return Err(SpecError::new(
            "algo",
            "\"ppo\" is now \"rl\": reinforcement learning on the environment's reward, with the optimizer of `optimizer = ...` (ppo, the default; trpo, a2c or reinforce)",
        ));
    }
    AlgoKind::from_name(&name).ok_or_else(|| SpecError::new("algo", format!("unknown algorithm '{name}'; one of {names}")))
}

/// The policy-learning algorithms.
const POLICY_ALGOS: [AlgoKind; 8] =
    [AlgoKind::Rl, AlgoKind::Gail, AlgoKind::Airl, AlgoKind::Gcl, AlgoKind::Bc, AlgoKind::Sqil, AlgoKind::Dac, AlgoKind::IqLearn];
const ONLINE_ALGOS: [AlgoKind; 4] = [AlgoKind::Rl, AlgoKind::Gail, AlgoKind::Airl, AlgoKind::Gcl];
/// The algorithms with stopping rules and an optimizer.
const TRAINING_ALGOS: [AlgoKind; 7] =
    [AlgoKind::Rl, AlgoKind::Gail, AlgoKind::Airl, AlgoKind::Gcl, AlgoKind::Sqil, AlgoKind::Dac, AlgoKind::IqLearn];
/// The algorithms that can be off-policy.
const OFF_POLICY_ALGOS: [AlgoKind; 4] = [AlgoKind::Rl, AlgoKind::Sqil, AlgoKind::Dac, AlgoKind::IqLearn];
/// The algorithms that are off-policy whatever `optimizer` says.
const ALWAYS_OFF_POLICY: [AlgoKind; 3] = [AlgoKind::Sqil, AlgoKind::Dac, AlgoKind::IqLearn];

/// Which algorithms read the top-level key `key`, and why another would not
/// (None: not a key any job reads; serde names it as unknown).
fn readers_of(key: &str) -> Option<(&'static [AlgoKind], &'static str)> {
    Some(match key {
        "gail" => (&[AlgoKind::Gail], "it configures algo = \"gail\""),
        "airl" => (&[AlgoKind::Airl], "it configures algo = \"airl\""),
        "gcl" => (&[AlgoKind::Gcl], "it configures algo = \"gcl\""),
        "maxent" => (&[AlgoKind::Maxent], "it configures algo = \"maxent\""),
        "dynamics" => (&[AlgoKind::Dynamics], "it configures algo = \"dynamics\""),
        "logs" => (&[AlgoKind::Dynamics], "only dynamics jobs read logs; the others learn from [demos]"),
        "env" => (
            &[
                AlgoKind::Rl,
                AlgoKind::Gail,
                AlgoKind::Airl,
                AlgoKind::Gcl,
                AlgoKind::Bc,
                AlgoKind::Maxent,
                AlgoKind::Sqil,
                AlgoKind::Dac,
                AlgoKind::IqLearn,
            ],
            "a dynamics fit reads logs, not an environment",
        ),
        "rollout" | "eval" | "policy" | "demos" => (&POLICY_ALGOS, "this job learns no policy by acting in an environment"),
        "learner" => (&POLICY_ALGOS, "a dynamics fit and MaxEnt's tabular solve run on the server's CPU"),
        "bc" => (&POLICY_ALGOS, "this job learns no policy to clone into"),
        "sac" | "replay" => {
            (&OFF_POLICY_ALGOS, "only off-policy jobs read it (algo = \"rl\" with optimizer = \"sac\", sqil, dac or iq_learn)")
        }
        "sqil" => (&[AlgoKind::Sqil], "it configures algo = \"sqil\""),
        "dac" => (&[AlgoKind::Dac], "it configures algo = \"dac\""),
        "iq_learn" => (&[AlgoKind::IqLearn], "it configures algo = \"iq_learn\""),
        "reward" => (&[AlgoKind::Rl], "a learned reward to train on belongs to algo = \"rl\"; this job learns its own"),
        "train" | "optimizer" => {
            (&TRAINING_ALGOS, "this job takes no policy-optimizer steps (behavioural cloning trains on the demonstrations alone)")
        }
        "ppo" | "trpo" | "a2c" | "reinforce" => {
            (&ONLINE_ALGOS, "this job takes no policy-optimizer steps (behavioural cloning trains on the demonstrations alone)")
        }
        _ => return None,
    })
}

fn refuse_foreign_tables(algo: AlgoKind, table: &Table) -> Result<(), SpecError> {
    for key in table.keys() {
        if let Some((readers, why)) = readers_of(key)
            && !readers.contains(&algo)
        {
            return Err(SpecError::new(key.as_str(), format!("a {} job has no [{key}]: {why}; remove it", algo.name())));
        }
    }
    Ok(())
}

/// Every top-level key a job file can have (besides `algo`), in the order
/// a person writes them: the scalars, then the tables.
const TOP_LEVEL_KEYS: [&str; 27] = [
    "name",
    "seed",
    "optimizer",
    "env",
    "logs",
    "rollout",
    "train",
    "eval",
    "policy",
    "learner",
    "demos",
    "bc",
    "ppo",
    "trpo",
    "a2c",
    "reinforce",
    "sac",
    "replay",
    "gail",
    "airl",
    "gcl",
    "sqil",
    "dac",
    "iq_learn",
    "reward",
    "maxent",
    "dynamics",
];

/// The top-level keys a job of `algo` reads.
fn keys_of(algo: AlgoKind) -> Vec<&'static str> {
    let reads = |key: &&str| readers_of(key).is_none_or(|(readers, _)| readers.contains(&algo));
    std::iter::once("algo").chain(TOP_LEVEL_KEYS.into_iter().filter(reads)).collect()
}

/// A key no job reads (`[trian]`, `sed = 1`) is refused naming the keys
/// this job reads, and the nearest key if it looks like a typo.
fn refuse_unknown_keys(algo: AlgoKind, table: &Table) -> Result<(), SpecError> {
    let Some(key) = table.keys().find(|k| !TOP_LEVEL_KEYS.contains(&k.as_str())) else { return Ok(()) };
    let keys = keys_of(algo);
    let guess = nearest(key, &keys).map(|g| format!(" (did you mean \"{g}\"?)")).unwrap_or_default();
    Err(SpecError::new(key.as_str(), format!("unknown field{guess}; a {} job reads {}", algo.name(), keys.join(", "))))
}

/// The key a typo of `word` most likely meant: the closest within two
/// edits (a swap of neighbours is one) and fewer than `word` has letters,
/// one this job reads (`readable`) before one it does not.
fn nearest(word: &str, readable: &[&'static str]) -> Option<&'static str> {
    let limit = 2.min(word.chars().count().saturating_sub(1));
    let all = std::iter::once("algo").chain(TOP_LEVEL_KEYS);
    let scored = all.map(|key| (edit_distance(word, key), !readable.contains(&key), key));
    scored.filter(|(d, _, _)| *d <= limit).min_by_key(|(d, unread, _)| (*d, *unread)).map(|(_, _, key)| key)
}

/// Edits (insertions, deletions, substitutions, swaps of neighbours) that
/// turn `a` into `b`: the optimal string alignment distance.
fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b): (Vec<char>, Vec<char>) = (a.chars().collect(), b.chars().collect());
    let mut rows = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for (i, row) in rows.iter_mut().enumerate() {
        row[0] = i;
    }
    for (j, cell) in rows[0].iter_mut().enumerate() {
        *cell = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            let mut best = (rows[i - 1][j] + 1).min(rows[i][j - 1] + 1).min(rows[i - 1][j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                best = best.min(rows[i - 2][j - 2] + 1);
            }
            rows[i][j] = best;
        }
    }
    rows[a.len()][b.len()]
}

/// `[env]`, `[rollout]`, `[eval]`, `[policy]` and `[demos]`: what is left of
/// a policy job once its algorithm took its own tables.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SharedTables {
    #[serde(default)]
    env: EnvSpec,
    #[serde(default)]
    rollout: RolloutConfig,
    #[serde(default)]
    eval: EvalConfig,
    #[serde(default)]
    policy: PolicyConfig,
    #[serde(default)]
    learner: LearnerConfig,
    #[serde(default)]
    demos: Option<DemosConfig>,
}

fn parse_policy(algo: AlgoKind, mut table: Table) -> Result<PolicySpec, SpecError> {
    let method = if algo == AlgoKind::Bc {
        let bc = take_table(&mut table, "bc")?.unwrap_or_default();
        if bc.contains_key("warm_start") {
            return Err(SpecError::new("bc.warm_start", "a bc job is the cloning itself; remove warm_start"));
        }
        Method::Bc(deserialize_at(Value::Table(bc), "bc")?)
    } else if ALWAYS_OFF_POLICY.contains(&algo) || table.get("optimizer").and_then(Value::as_str) == Some(SAC) {
        Method::OffPolicy(parse_off_policy(algo, &mut table)?)
    } else {
        Method::Online(parse_online(algo, &mut table)?)
    };
    let shared: SharedTables = deserialize_at(Value::Table(table), "")?;
    Ok(PolicySpec {
        env: shared.env,
        rollout: shared.rollout,
        eval: shared.eval,
        policy: shared.policy,
        learner: shared.learner,
        demos: shared.demos,
        method,
    })
}

/// `optimizer = "sac"`: the off-policy learner.
const SAC: &str = "sac";

fn parse_off_policy(algo: AlgoKind, table: &mut Table) -> Result<OffPolicy, SpecError> {
    match table.remove("optimizer") {
        Some(Value::String(name)) if name == SAC => {}
        None => {}
        Some(other) => return Err(SpecError::new("optimizer", format!("a {} job's optimizer is sac, not {other}", algo.name()))),
    }
    let reward = match algo {
        AlgoKind::Rl => match take_table(table, "reward")? {
            Some(from) => OffPolicyReward::Transferred(deserialize_at(Value::Table(from), "reward")?),
            None => OffPolicyReward::Env,
        },
        AlgoKind::Sqil => OffPolicyReward::Sqil(take_or_default(table, "sqil")?),
        AlgoKind::Dac => OffPolicyReward::Dac(take_or_default(table, "dac")?),
        AlgoKind::IqLearn => OffPolicyReward::IqLearn(take_or_default(table, "iq_learn")?),
        other => {
            return Err(SpecError::new(
                "optimizer",
                format!(
                    "sac is the policy step of the off-policy jobs; a {} job is on-policy: use ppo, trpo, a2c or reinforce",
                    other.name()
                ),
            ));
        }
    };
    let foreign = OptimizerKind::ALL.map(OptimizerKind::name).into_iter().chain(["bc"]).find(|k| table.contains_key(*k));
    if let Some(key) = foreign {
        return Err(SpecError::new(key, format!("this job's optimizer is sac: remove [{key}]")));
    }
    let train = take_or_default(table, "train")?;
    Ok(OffPolicy { train, sac: take_or_default(table, "sac")?, replay: take_or_default(table, "replay")?, reward })
}

fn parse_online(algo: AlgoKind, table: &mut Table) -> Result<Online, SpecError> {
    if let Some(key) = ["sac", "replay"].into_iter().find(|k| table.contains_key(*k)) {
        return Err(SpecError::new(key, format!("[{key}] belongs to off-policy jobs: set optimizer = \"sac\" to use it, or remove it")));
    }
    let kind: OptimizerKind = take(table, "optimizer")?.unwrap_or_default();
    if let Some(other) = OptimizerKind::ALL.into_iter().find(|k| *k != kind && table.contains_key(k.name())) {
        let (o, k) = (other.name(), kind.name());
        return Err(SpecError::new(o, format!("this job's optimizer is {k}: set optimizer = \"{o}\" to use [{o}], or remove the table")));
    }
    let optimizer = match kind {
        OptimizerKind::Ppo => Optimizer::Ppo(take_or_default(table, "ppo")?),
        OptimizerKind::Trpo => Optimizer::Trpo(take_or_default(table, "trpo")?),
        OptimizerKind::A2c => Optimizer::A2c(take_or_default(table, "a2c")?),
        OptimizerKind::Reinforce => Optimizer::Reinforce(take_or_default(table, "reinforce")?),
    };
    let reward = match algo {
        AlgoKind::Gail => Reward::Gail(take_or_default(table, "gail")?),
        AlgoKind::Airl => {
            let mut airl: crate::AirlConfig = take_or_default(table, "airl")?;
            // Resolved, so spec.toml shows the γ the shaping uses.
            airl.gamma = Some(airl.discount(optimizer.gamma()));
            Reward::Airl(airl)
        }
        AlgoKind::Gcl => Reward::Gcl(take_or_default(table, "gcl")?),
        _ => match take_table(table, "reward")? {
            Some(from) => Reward::Transferred(deserialize_at(Value::Table(from), "reward")?),
            None => Reward::Env,
        },
    };
    let warm_start = match take_table(table, "bc")? {
        None => None,
        Some(mut bc) => {
            let warm: bool = bc.remove("warm_start").map(|v| deserialize_at(v, "bc.warm_start")).transpose()?.unwrap_or(false);
            if !warm {
                return Err(SpecError::new(
                    "bc",
                    format!("in a {} job [bc] is the warm start: set warm_start = true, or remove the table", algo.name()),
                ));
            }
            Some(deserialize_at(Value::Table(bc), "bc")?)
        }
    };
    let train = take_or_default(table, "train")?;
    Ok(Online { train, optimizer, reward, warm_start })
}

/// Removes `key` and reads it; errors name `key` (and the field inside).
fn take<T: DeserializeOwned>(table: &mut Table, key: &str) -> Result<Option<T>, SpecError> {
    table.remove(key).map(|v| deserialize_at(v, key)).transpose()
}

fn take_or_default<T: DeserializeOwned + Default>(table: &mut Table, key: &str) -> Result<T, SpecError> {
    Ok(take(table, key)?.unwrap_or_default())
}

fn take_table(table: &mut Table, key: &str) -> Result<Option<Table>, SpecError> {
    match table.remove(key) {
        None => Ok(None),
        Some(Value::Table(t)) => Ok(Some(t)),
        Some(_) => Err(SpecError::new(key, format!("must be a table ([{key}])"))),
    }
}

/// Deserializes `value`, found at `prefix` in the file, naming the field of
/// the first error (`ppo.learning_rate`).
fn deserialize_at<T: DeserializeOwned>(value: Value, prefix: &str) -> Result<T, SpecError> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let inner = e.path().to_string();
        let field = match (prefix, inner.as_str()) {
            ("", ".") => "(file)".to_string(),
            ("", path) => path.to_string(),
            (prefix, ".") => prefix.to_string(),
            (prefix, path) => format!("{prefix}.{path}"),
        };
        // The message alone: its own "in `key`" trailer would repeat the field.
        SpecError::new(field, e.into_inner().message().trim().to_string())
    })
}

pub(crate) fn to_toml(spec: &JobSpec) -> String {
    let mut t = Table::new();
    t.insert("algo".into(), spec.algo().name().into());
    t.insert("name".into(), spec.name.clone().into());
    t.insert("seed".into(), Value::Integer(spec.seed as i64));
    match &spec.kind {
        JobKind::Policy(p) => write_policy(&mut t, p),
        JobKind::Maxent(m) => {
            put(&mut t, "env", &m.env);
            put(&mut t, "maxent", &m.maxent);
        }
        JobKind::Dynamics(d) => {
            put(&mut t, "logs", &d.logs);
            put(&mut t, "dynamics", &d.dynamics);
        }
    }
    toml::to_string(&t).expect("job specs serialize")
}

fn write_policy(t: &mut Table, p: &PolicySpec) {
    match &p.method {
        Method::Online(o) => drop(t.insert("optimizer".into(), o.optimizer.kind().name().into())),
        Method::OffPolicy(_) => drop(t.insert("optimizer".into(), SAC.into())),
        Method::Bc(_) => {}
    }
    put(t, "env", &p.env);
    put(t, "rollout", &p.rollout);
    if let Some(train) = p.train() {
        put(t, "train", train);
    }
    put(t, "eval", &p.eval);
    put(t, "policy", &p.policy);
    if p.learner != LearnerConfig::default() {
        put(t, "learner", &p.learner);
    }
    match &p.method {
        Method::Bc(bc) => put(t, "bc", bc),
        Method::OffPolicy(o) => {
            put(t, "sac", &o.sac);
            put(t, "replay", &o.replay);
            match &o.reward {
                OffPolicyReward::Sqil(c) => put(t, "sqil", c),
                OffPolicyReward::Dac(c) => put(t, "dac", c),
                OffPolicyReward::IqLearn(c) => put(t, "iq_learn", c),
                OffPolicyReward::Transferred(c) => put(t, "reward", c),
                OffPolicyReward::Env => {}
            }
        }
        Method::Online(o) => {
            match &o.optimizer {
                Optimizer::Ppo(c) => put(t, "ppo", c),
                Optimizer::Trpo(c) => put(t, "trpo", c),
                Optimizer::A2c(c) => put(t, "a2c", c),
                Optimizer::Reinforce(c) => put(t, "reinforce", c),
            }
            match &o.reward {
                Reward::Env => {}
                Reward::Transferred(c) => put(t, "reward", c),
                Reward::Gail(c) => put(t, "gail", c),
                Reward::Airl(c) => put(t, "airl", c),
                Reward::Gcl(c) => put(t, "gcl", c),
            }
            if let Some(bc) = &o.warm_start {
                let mut table = Table::new();
                table.insert("warm_start".into(), true.into());
                if let Ok(Value::Table(fields)) = Value::try_from(bc) {
                    table.extend(fields);
                }
                t.insert("bc".into(), Value::Table(table));
            }
        }
    }
    if let Some(demos) = &p.demos {
        put(t, "demos", demos);
    }
}

fn put<T: Serialize>(t: &mut Table, key: &str, value: &T) {
    t.insert(key.into(), Value::try_from(value).expect("job tables serialize to TOML"));
}
