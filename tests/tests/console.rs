//! The web console in a real browser (Debian's headless Chromium, driven
//! over WebDriver): sign in with the client token, see a running job appear
//! and its curve grow without a reload, open its page and its reward map,
//! cancel it, submit a bad job file and see the field named, see the
//! workers. Screenshots of every page go to target/console/ for review.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::time::Duration;

use irl_tests::webdriver::{self, Browser};
use irl_tests::*;
use serde_json::json;

const CLIENT: &str = "client-token-console-0123456789";
const WORKER: &str = "worker-token-console-0123456789";

/// A GAIL job on uav-landing that evaluates every 2 iterations of 512 env
/// steps and would run far longer than the test.
const JOB: &str = r#"
name = "console-uav"
algo = "gail"
seed = 1

[env]
id = "uav-landing"
clock_speed = 0.0

[demos]
path = "pilot.safetensors"

[rollout]
num_envs = 4
steps_per_env = 128
envs_per_task = 2

[train]
max_iterations = 100000

[eval]
episodes = 4
every = 2
final_episodes = 4
"#;

fn screenshots() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/console")
}

/// (status code, body) of a GET on the console, with these extra headers;
/// code 0 if it did not answer.
fn get(addr: &str, path: &str, headers: &[(&str, &str)]) -> (u16, String) {
    let mut stream = std::net::TcpStream::connect(addr).expect("connect to the console");
    let extra: String = headers.iter().map(|(k, v)| format!("{k}: {v}\r\n")).collect();
    // A server that closes the connection (TLS refusing plain HTTP) may do
    // so before the request is written: no answer, code 0.
    let mut text = String::new();
    if write!(stream, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{extra}Connection: close\r\n\r\n").is_ok() {
        let _ = stream.read_to_string(&mut text);
    }
    let code = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default())
}

/// A server in `dir` with both tokens and the console on a free port, plus
/// `extra` flags: the server, the console's address, the worker token file.
fn console_server(dir: &std::path::Path, extra: &[&str]) -> (Server, String, std::path::PathBuf) {
    let client_file = write(dir, "client.token", CLIENT);
    let worker_file = write(dir, "worker.token", WORKER);
    let addr = format!("127.0.0.1:{}", free_port());
    let mut args = vec!["--client-token-file", client_file.to_str().unwrap(), "--worker-token-file", worker_file.to_str().unwrap()];
    args.extend(["--http-listen", addr.as_str()]);
    args.extend(extra);
    let server = Server::start_with(&dir.join("data"), &args);
    (server, addr, worker_file)
}

fn int(value: serde_json::Value) -> i64 {
    value.as_i64().or_else(|| value.as_str().and_then(|s| s.parse().ok())).unwrap_or(0)
}

#[test]
fn the_console_shows_a_job_live_cancels_it_names_a_bad_field_and_needs_the_token() {
    assert!(
        webdriver::available(),
        "chromium and chromedriver are not installed: scripts/test.sh installs them (Debian chromium, chromium-driver)"
    );
    let tmp = TempDir::new("console");
    let (server, addr, worker_file) = console_server(tmp.path(), &[]);
    let _worker = server.worker_with(3, &["--token-file", worker_file.to_str().unwrap()]);
    let base = format!("http://{addr}");
    // The console's port is bound once the server has opened its store.
    wait_listening(&addr);

    // Without the client token: the API refuses, pages go to the sign-in form.
    assert_eq!(get(&addr, "/api/jobs", &[]).0, 401);
    assert_eq!(get(&addr, "/api/jobs", &[("authorization", &format!("Bearer {WORKER}"))]).0, 403);
    assert_eq!(get(&addr, "/", &[]).0, 303);
    let (code, body) = get(&addr, "/api/jobs", &[("authorization", &format!("Bearer {CLIENT}"))]);
    assert_eq!((code, body.as_str()), (200, "[]"));

    let pilot = tmp.path().join("pilot.safetensors");
    ok(irl(&["demos", "pilot", "--episodes", "10", "--out", pilot.to_str().unwrap()]), "pilot demos");
    let job_file = write(tmp.path(), "job.toml", JOB);

    let browser = Browser::start(1400, 1100);
    browser.goto(&format!("{base}/jobs"));
    browser.wait_for("the sign-in form", "return location.pathname === '/login'", Duration::from_secs(20));
    browser.screenshot(&screenshots().join("login.png"));
    browser.type_into("input[name=token]", CLIENT);
    browser.click("form button[type=submit]");
    browser.wait_for("the jobs page after signing in", "return document.body.dataset.page === 'jobs'", Duration::from_secs(20));

    let id = ok(server.irl(&["submit", job_file.to_str().unwrap(), "--token", CLIENT]), "submit").trim().to_string();
    let row = format!("tr[data-job='{id}']");
    let iteration_cell = format!("const r = document.querySelector(\"{row}\"); return r && Number(r.children[5].textContent);");
    let first = int(browser.wait_for("the job in the list", &iteration_cell, Duration::from_secs(60)));
    let grown = format!(
        "const r = document.querySelector(\"{row}\"); return r && Number(r.children[5].textContent) > {first} && r.children[2].textContent;"
    );
    assert_eq!(browser.wait_for("its iteration growing without a reload", &grown, Duration::from_secs(60)), json!("running"));
    browser.screenshot(&screenshots().join("jobs.png"));

    browser.click(&format!("a[href='/jobs/{id}']"));
    let curve_at =
        "const c = document.getElementById('curves'); return c && c.complete && c.naturalWidth > 0 && Number(c.dataset.iteration);";
    let shown = int(browser.wait_for("the learning curves", curve_at, Duration::from_secs(60)));
    let evals = int(browser.wait_for(
        "the evaluations table",
        "return document.querySelectorAll('#evals tbody tr').length",
        Duration::from_secs(30),
    ));
    let later = format!(
        "const c = document.getElementById('curves'); return Number(c.dataset.iteration) > {shown} && document.querySelectorAll('#evals tbody tr').length > {evals};"
    );
    browser.wait_for("the curve growing without a reload", &later, Duration::from_secs(60));
    browser.wait_for(
        "the reward heatmap",
        "const r = document.getElementById('reward'); return r.complete && r.naturalWidth > 600 && !r.hidden;",
        Duration::from_secs(60),
    );
    browser.screenshot(&screenshots().join("job.png"));

    // The live view: the policy flies; the person takes the controls with
    // T, holds the up arrow (a real key-down, then key-up), and gives them back.
    browser.click("#live-link");
    browser.wait_for("the live page", "return document.body.dataset.page === 'live'", Duration::from_secs(20));
    browser.eval("document.getElementById('clock').value = '4';", json!([]));
    browser.click("#start");
    browser.wait_for(
        "the policy flying",
        "return document.getElementById('who-flies').textContent === 'the policy flies'",
        Duration::from_secs(60),
    );
    browser.keys(&[(true, "t"), (false, "t"), (true, "\u{E013}")]);
    browser.wait_for("the person flying", "return document.getElementById('who-flies').textContent === 'you fly'", Duration::from_secs(20));
    browser.screenshot(&screenshots().join("live.png"));
    std::thread::sleep(Duration::from_millis(500));
    browser.keys(&[(false, "\u{E013}"), (true, "t"), (false, "t")]);
    browser.wait_for(
        "the policy flying again",
        "return document.getElementById('who-flies').textContent === 'the policy flies'",
        Duration::from_secs(20),
    );
    let flown = browser.wait_for(
        "an episode with the person's steps stored",
        "const r = document.querySelector('#episodes tbody tr'); return r && Number(document.getElementById('stored').textContent) > 0 && Number(r.children[2].textContent);",
        Duration::from_secs(60),
    );
    assert!(int(flown.clone()) > 0, "{flown}");
    browser.goto(&format!("{base}/jobs/{id}"));
    browser.wait_for("the job page again", "return document.body.dataset.page === 'job'", Duration::from_secs(20));

    browser.click("#cancel");
    browser.wait_for(
        "the state changing to cancelled",
        "return document.getElementById('job-state').textContent === 'cancelled'",
        Duration::from_secs(60),
    );
    let jobs = ok(server.irl(&["jobs", "--token", CLIENT]), "irl jobs");
    assert!(jobs.lines().any(|l| l.contains(&id) && l.contains("cancelled")), "{jobs}");
    browser.wait_for(
        "the artifacts of the cancelled job",
        "return document.querySelectorAll('#artifacts li').length > 0",
        Duration::from_secs(30),
    );
    browser.screenshot(&screenshots().join("job-cancelled.png"));

    browser.goto(&format!("{base}/submit"));
    browser.type_into("#spec-toml", "name = \"bad\"\nalgo = \"rl\"\n\n[env]\nid = \"CartPole-v1\"\n\n[train]\nmax_iterations = \"many\"\n");
    browser.click("#submit-form button[type=submit]");
    let error = browser.wait_for(
        "the refused field named",
        "const e = document.getElementById('submit-error'); return !e.hidden && e.textContent;",
        Duration::from_secs(20),
    );
    assert!(error.as_str().unwrap().contains("train.max_iterations"), "{error}");
    browser.screenshot(&screenshots().join("submit.png"));

    browser.goto(&format!("{base}/workers"));
    let worker = browser.wait_for(
        "the connected worker",
        "const r = document.querySelector('#workers tbody tr'); return r && r.textContent;",
        Duration::from_secs(20),
    );
    assert!(worker.as_str().unwrap().contains("uav-landing"), "{worker}");
    browser.screenshot(&screenshots().join("workers.png"));
}

/// With the server's TLS certificate the console speaks HTTPS only, and its
/// sign-in cookie is Secure and HttpOnly.
#[test]
fn with_tls_the_console_is_https_and_its_cookie_is_secure() {
    let tmp = TempDir::new("console-tls");
    let pki = make_pki(tmp.path());
    let tls = ["--tls-cert", pki.server_cert.to_str().unwrap(), "--tls-key", pki.server_key.to_str().unwrap()];
    let (_server, addr, _) = console_server(tmp.path(), &tls);
    wait_listening(&addr);
    // Python's own TLS client, trusting only the test CA.
    let script = r#"
import ssl, sys, urllib.request, urllib.error
ca, base, token = sys.argv[1:]
ctx = ssl.create_default_context(cafile=ca)
def status(req):
    try:
        return urllib.request.urlopen(req, context=ctx).status
    except urllib.error.HTTPError as e:
        return e.code
print(status(urllib.request.Request(base + "/api/jobs")))
print(status(urllib.request.Request(base + "/api/jobs", headers={"authorization": "Bearer " + token})))
class Keep(urllib.request.HTTPRedirectHandler):
    def redirect_request(self, *a, **k):
        return None
opener = urllib.request.build_opener(Keep, urllib.request.HTTPSHandler(context=ctx))
try:
    opener.open(urllib.request.Request(base + "/login", data=("token=" + token + "&next=/").encode()))
except urllib.error.HTTPError as e:
    print(e.code, e.headers["set-cookie"])
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script, pki.ca.to_str().unwrap(), &format!("https://{addr}"), CLIENT])
        .output()
        .expect("python3");
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.get(..2), Some(&["401", "200"][..]), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let cookie = lines.get(2).copied().unwrap_or_default();
    assert!(cookie.starts_with("303 irl_token=") && cookie.contains("HttpOnly") && cookie.contains("Secure"), "{cookie}");
    // Plain HTTP on the same port gets no page.
    let (code, _) = get(&addr, "/api/jobs", &[]);
    assert_eq!(code, 0, "plain HTTP answered on the TLS console");
}

/// One raw HTTP/1.1 request: (status code, head, body). `headers` may name
/// the Host (else the console's address); a chunked body is joined.
fn http(addr: &str, method: &str, path: &str, headers: &[(&str, &str)], body: &str) -> (u16, String, String) {
    let mut stream = std::net::TcpStream::connect(addr).expect("connect to the console");
    let mut head = String::new();
    if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("host")) {
        head.push_str(&format!("Host: {addr}\r\n"));
    }
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    let request = format!("{method} {path} HTTP/1.1\r\n{head}Content-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len());
    let mut raw = Vec::new();
    if stream.write_all(request.as_bytes()).is_ok() {
        let _ = stream.read_to_end(&mut raw);
    }
    let text = String::from_utf8_lossy(&raw).to_string();
    let code = text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let (head, body) = text.split_once("\r\n\r\n").map(|(h, b)| (h.to_string(), b.to_string())).unwrap_or_default();
    let body = if head.to_ascii_lowercase().contains("transfer-encoding: chunked") { dechunk(&body) } else { body };
    (code, head, body)
}

/// A chunked body's data.
fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = body.split_once("\r\n") {
        let Ok(size) = usize::from_str_radix(size.trim(), 16) else { break };
        if size == 0 || rest.len() < size {
            break;
        }
        out.push_str(&rest[..size]);
        body = rest[size..].strip_prefix("\r\n").unwrap_or(&rest[size..]);
    }
    out
}

fn state_of(addr: &str, id: &str) -> String {
    let (_, _, body) = http(addr, "GET", &format!("/api/jobs/{id}"), &[], "");
    serde_json::from_str::<serde_json::Value>(&body).map(|j| j["state"].as_str().unwrap_or_default().to_string()).unwrap_or_default()
}

/// A server without tokens, its console on a free loopback port.
fn tokenless_console(dir: &std::path::Path) -> (Server, String) {
    let addr = format!("127.0.0.1:{}", free_port());
    let server = Server::start_with(&dir.join("data"), &["--http-listen", addr.as_str()]);
    wait_listening(&addr);
    (server, addr)
}

/// A page of another site that the browser was made to send to 127.0.0.1
/// (DNS rebinding: its own name in Host) changes nothing; nor does one that
/// names this console but comes from another origin.
#[test]
fn a_console_without_tokens_answers_only_to_its_own_name_and_pages() {
    let tmp = TempDir::new("console-host");
    let (server, addr) = tokenless_console(tmp.path());
    let job_file = write(tmp.path(), "job.toml", TINY_JOB);
    // No worker: the job stays running.
    let id = ok(server.irl(&["submit", job_file.to_str().unwrap()]), "submit").trim().to_string();
    let evil = ("Host", "evil.example");
    let ours = ("x-irl-console", "1");

    let (code, _, body) = http(&addr, "GET", "/api/jobs", &[evil], "");
    assert_eq!(code, 403, "{body}");
    assert!(body.contains("evil.example"), "{body}");
    for host in [addr.clone(), addr.replace("127.0.0.1", "localhost")] {
        assert_eq!(http(&addr, "GET", "/api/jobs", &[("Host", &host)], "").0, 200, "{host}");
    }
    assert_eq!(http(&addr, "POST", &format!("/api/jobs/{id}/cancel"), &[evil, ours], "{}").0, 403);
    let submission = json!({ "spec_toml": TINY_JOB }).to_string();
    assert_eq!(http(&addr, "POST", "/api/jobs", &[evil, ours, ("content-type", "application/json")], &submission).0, 403);
    let origin = ("Origin", "http://evil.example");
    assert_eq!(http(&addr, "POST", &format!("/api/jobs/{id}/cancel"), &[origin, ours], "{}").0, 403);
    // The GET that opens a live session, from another site: refused before
    // Pilot is asked (which would refuse an rl job with 409).
    let live = format!("/api/jobs/{id}/live");
    assert_eq!(http(&addr, "GET", &live, &[("Sec-Fetch-Site", "cross-site")], "").0, 403);
    assert_eq!(http(&addr, "GET", &live, &[origin], "").0, 403);
    assert_eq!(http(&addr, "GET", &live, &[("Sec-Fetch-Site", "same-origin")], "").0, 409);
    let (_, _, jobs) = http(&addr, "GET", "/api/jobs", &[], "");
    assert_eq!(serde_json::from_str::<serde_json::Value>(&jobs).unwrap().as_array().unwrap().len(), 1, "{jobs}");
    assert_eq!(state_of(&addr, &id), "running");

    // From the console's own page: cancelled.
    let own = format!("http://{addr}");
    assert_eq!(http(&addr, "POST", &format!("/api/jobs/{id}/cancel"), &[("Origin", &own), ours], "{}").0, 200);
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while state_of(&addr, &id) != "cancelled" {
        assert!(std::time::Instant::now() < deadline, "the job was not cancelled within 60 s");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The console's answers a new user and an operator found wrong: an ended
/// job's cancel, `[expert]`, a demo file whose lengths overflow, the job
/// page's order and links, and an artifact download that is streamed.
#[test]
fn the_console_explains_refusals_and_streams_artifacts() {
    let tmp = TempDir::new("console-answers");
    let (server, addr) = tokenless_console(tmp.path());
    let ours = ("x-irl-console", "1");
    let as_json = ("content-type", "application/json");

    // [expert] is the CLI's: said so, as the CLI and the Python client do.
    let expert = json!({ "spec_toml": format!("{TINY_JOB}\n[expert]\nepisodes = 10\n") }).to_string();
    let (code, _, body) = http(&addr, "POST", "/api/jobs", &[ours, as_json], &expert);
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("expert: the [expert] table tells the irl CLI") && body.contains("record the demos first"), "{body}");

    // A demo file whose episode lengths wrap around: 400 naming the field,
    // not a panic (500).
    let overflow =
        std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions/demo_file/episode-lengths-overflow.safetensors"))
            .unwrap();
    use base64::Engine;
    let gail = "algo = \"gail\"\n[env]\nid = \"CartPole-v1\"\n[demos]\npath = \"d.safetensors\"\n";
    let upload = json!({ "spec_toml": gail, "demos_base64": base64::engine::general_purpose::STANDARD.encode(&overflow) }).to_string();
    let (code, _, body) = http(&addr, "POST", "/api/jobs", &[ours, as_json], &upload);
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("episode_lengths"), "{body}");

    let job_file = write(tmp.path(), "job.toml", TINY_JOB);
    let id = ok(server.irl(&["submit", job_file.to_str().unwrap()]), "submit").trim().to_string();
    let (_, _, page) = http(&addr, "GET", &format!("/jobs/{id}"), &[], "");
    let at = |needle: &str| page.find(needle).unwrap_or_else(|| panic!("no {needle} in the job page"));
    assert!(at("id=\"finished\"") < at("id=\"evals\""), "the summary and artifacts come before the evaluations table");
    assert!(!page.contains("live-link"), "an rl job has no live view");

    assert_eq!(http(&addr, "POST", &format!("/api/jobs/{id}/cancel"), &[ours], "{}").0, 200);
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while state_of(&addr, &id) != "cancelled" {
        assert!(std::time::Instant::now() < deadline, "the job was not cancelled within 60 s");
        std::thread::sleep(Duration::from_millis(200));
    }
    let (code, _, body) = http(&addr, "POST", &format!("/api/jobs/{id}/cancel"), &[ours], "{}");
    assert_eq!(code, 200, "{body}");
    let answer: serde_json::Value = serde_json::from_str(&body).unwrap();
    assert_eq!(answer["message"], format!("job {id} had already ended (cancelled); nothing to cancel"));
    assert_eq!(answer["state"], "cancelled");

    // The job file, downloaded: the same bytes, sent as a stream (chunked),
    // not a buffer of the whole file (which would carry a content-length).
    let (_, _, list) = http(&addr, "GET", &format!("/api/jobs/{id}/artifacts"), &[], "");
    let list: serde_json::Value = serde_json::from_str(&list).unwrap();
    let file = list.as_array().unwrap().iter().find(|f| f["bytes"].as_u64() > Some(0)).expect("an artifact that is not empty");
    let name = file["name"].as_str().unwrap();
    let (code, head, body) = http(&addr, "GET", &format!("/api/jobs/{id}/artifacts/{name}"), &[], "");
    assert_eq!(code, 200, "{head}");
    assert!(head.to_ascii_lowercase().contains("transfer-encoding: chunked"), "{head}");
    assert_eq!(body.len() as u64, file["bytes"].as_u64().unwrap(), "{name}");
    assert_eq!(http(&addr, "GET", &format!("/api/jobs/{id}/artifacts/nothing.bin"), &[], "").0, 404);
}

/// Live views beyond a job's share of its workers' slots are refused with
/// 429 (as docs/CONSOLE.md says), so that training keeps its slots.
#[test]
fn a_live_view_beyond_the_jobs_share_of_slots_is_429() {
    let tmp = TempDir::new("console-live-share");
    let (server, addr) = tokenless_console(tmp.path());
    let _worker = server.worker(2);
    let pilot = tmp.path().join("pilot.safetensors");
    ok(irl(&["demos", "pilot", "--episodes", "10", "--out", pilot.to_str().unwrap()]), "pilot demos");
    let job_file = write(tmp.path(), "job.toml", JOB);
    let id = ok(server.irl(&["submit", job_file.to_str().unwrap()]), "submit").trim().to_string();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while !http(&addr, "GET", "/api/workers", &[], "").2.contains("uav-landing") {
        assert!(std::time::Instant::now() < deadline, "the worker did not connect within 60 s");
        std::thread::sleep(Duration::from_millis(200));
    }
    // The first view's stream stays open; of 2 slots it may hold one.
    let path = format!("/api/jobs/{id}/live?clock_speed=4");
    let mut first = std::net::TcpStream::connect(&addr).unwrap();
    write!(first, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut head = [0u8; 12];
    first.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200", "{}", String::from_utf8_lossy(&head));
    let (code, _, body) = http(&addr, "GET", &path, &[], "");
    assert_eq!(code, 429, "{body}");
    assert!(body.contains("at most half of the 2 slot(s)"), "{body}");
    drop(first);
}
