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
