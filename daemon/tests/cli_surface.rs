//! The CLI (`client/`) reaches the daemon only through its entry point, never through the
//! pipeline stages the `internals` feature exposes: in a workspace build another crate
//! (`terraspec-bench`) turns that feature on, so a use of a stage would compile there and
//! break the CLI built alone. Every `terraspecd` path in `client/src` is read as Rust tokens
//! (proc-macro2: comments, doc links and strings never count) and must name a root item
//! that is not a stage; a glob or a renamed import of the crate is refused too, since what
//! it reaches depends on the features.

#![allow(clippy::unwrap_used, reason = "a test: a panic is its failure report, helpers included")]

use std::path::Path;
use std::str::FromStr;

use proc_macro2::{Delimiter, Spacing, TokenStream, TokenTree};

#[test]
fn the_cli_uses_no_stage_of_the_daemon() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let stages = stage_names(&std::fs::read_to_string(root.join("daemon/src/lib.rs")).unwrap());
    assert!(stages.contains(&"inference".to_string()) && stages.len() >= 5, "{stages:?}");
    let mut files = Vec::new();
    rust_files(&root.join("client/src"), &mut files);
    assert!(files.len() > 10, "client/src has {} files", files.len());
    let mut found = Vec::new();
    let mut paths = 0;
    for file in &files {
        let tokens: Vec<TokenTree> =
            TokenStream::from_str(&std::fs::read_to_string(file).unwrap()).unwrap().into_iter().collect();
        let (faults, seen) = stage_uses(&tokens, &stages);
        paths += seen;
        found.extend(faults.into_iter().map(|f| format!("{}: {f}", file.display())));
    }
    assert!(paths >= 3, "the scan found only {paths} terraspecd paths in the CLI");
    assert!(found.is_empty(), "the CLI reaches the daemon's internals:\n{}", found.join("\n"));
}

#[test]
fn the_scan_catches_a_stage_a_glob_and_a_rename() {
    let stages = stage_names("stages!(inference, intake, ops);");
    assert_eq!(stages, ["inference", "intake", "ops"]);
    let scan = |src: &str| stage_uses(&TokenStream::from_str(src).unwrap().into_iter().collect::<Vec<_>>(), &stages);
    assert_eq!(scan("use terraspecd::{Daemon, Signals}; fn f() { terraspecd::Daemon::build(); }"), (vec![], 3));
    assert_eq!(scan("// terraspecd::inference\nconst S: &str = \"terraspecd::ops\";"), (vec![], 0));
    let (faults, _) = scan("fn f() { let x = terraspecd::inference::Engine::new(); }");
    assert_eq!(faults, ["terraspecd::inference"]);
    let (faults, _) = scan("use terraspecd::{Daemon, ops::clock};");
    assert_eq!(faults, ["terraspecd::ops"]);
    let (faults, _) = scan("mod m { use terraspecd::*; }");
    assert_eq!(faults, ["terraspecd::* (a glob)"]);
    let (faults, _) = scan("use terraspecd as d;");
    assert_eq!(faults, ["terraspecd not followed by a path"]);
}

/// The stage folders `daemon/src/lib.rs` declares with `stages!(…)`.
fn stage_names(lib: &str) -> Vec<String> {
    let tokens: Vec<TokenTree> = TokenStream::from_str(lib).unwrap().into_iter().collect();
    let call = tokens.windows(3).find_map(|w| match w {
        [TokenTree::Ident(name), TokenTree::Punct(bang), TokenTree::Group(args)]
            if name == "stages" && bang.as_char() == '!' && args.delimiter() == Delimiter::Parenthesis =>
        {
            Some(args.stream())
        }
        _ => None,
    });
    let idents = call.expect("daemon/src/lib.rs declares its stages with stages!(…)").into_iter();
    idents.filter_map(|t| if let TokenTree::Ident(i) = t { Some(i.to_string()) } else { None }).collect()
}

/// The faults among the `terraspecd` paths in `tokens` (groups included), and how many paths
/// it read.
fn stage_uses(tokens: &[TokenTree], stages: &[String]) -> (Vec<String>, usize) {
    let (mut faults, mut paths) = (Vec::new(), 0);
    for (i, token) in tokens.iter().enumerate() {
        match token {
            TokenTree::Group(g) => {
                let (f, n) = stage_uses(&g.stream().into_iter().collect::<Vec<_>>(), stages);
                faults.extend(f);
                paths += n;
            }
            TokenTree::Ident(id) if id == "terraspecd" => {
                let heads = match tokens.get(i + 1..i + 4) {
                    Some([TokenTree::Punct(a), TokenTree::Punct(b), head]) if is_path_sep(a, b) => path_heads(head),
                    _ => Err("terraspecd not followed by a path".to_string()),
                };
                match heads {
                    Ok(heads) => {
                        paths += heads.len();
                        faults.extend(
                            heads.into_iter().filter(|h| stages.contains(h)).map(|h| format!("terraspecd::{h}")),
                        );
                    }
                    Err(fault) => faults.push(fault),
                }
            }
            _ => {}
        }
    }
    (faults, paths)
}

/// The first segment of each path after `terraspecd::`: one ident, or those of a `{…}` list.
fn path_heads(head: &TokenTree) -> Result<Vec<String>, String> {
    match head {
        TokenTree::Ident(i) => Ok(vec![i.to_string()]),
        TokenTree::Punct(p) if p.as_char() == '*' => Err("terraspecd::* (a glob)".to_string()),
        TokenTree::Group(g) if g.delimiter() == Delimiter::Brace => {
            let items: Vec<TokenTree> = g.stream().into_iter().collect();
            let comma = |t: &TokenTree| matches!(t, TokenTree::Punct(p) if p.as_char() == ',');
            let lists: Vec<Vec<String>> =
                items.split(comma).filter_map(<[_]>::first).map(path_heads).collect::<Result<_, _>>()?;
            Ok(lists.concat())
        }
        _ => Err("terraspecd not followed by a path".to_string()),
    }
}

fn is_path_sep(a: &proc_macro2::Punct, b: &proc_macro2::Punct) -> bool {
    a.as_char() == ':' && a.spacing() == Spacing::Joint && b.as_char() == ':'
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}
