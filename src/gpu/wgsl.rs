//! Kernel sources as compiled: the host's constants prepended to the WGSL
//! (`const NAME: u32 = V;`), so that each value that the dispatch
//! arithmetic in Rust and the kernel's loops, arrays and `@workgroup_size`
//! share is defined once, in Rust; and `//#unroll` blocks expanded, so that
//! a kernel whose accumulators must live in registers (llvmpipe keeps an
//! indexed array in memory) still takes its pixel count as a parameter.
//!
//! Constants are prepended rather than pipeline `override`s because array
//! sizes in workgroup and function memory, and the unrolling, need values
//! known when the module is parsed.
//!
//! An unroll block:
//! ```text
//! //#unroll i PIXELS
//! acc{i} = mac(acc{i}, subgroupBroadcast(x{i/SUBGROUP_WIDTH}, {i%SUBGROUP_WIDTH}u), ...);
//! //#end
//! ```
//! repeats its lines for `i` in `0..PIXELS`; `{i}`, `{i/N}` and `{i%N}` are
//! replaced, `N` a number or a constant's name. Blocks nest: an inner
//! block is expanded after the outer one, so its lines may use both
//! variables (`s{k}_{r}` over `k` and `r`).

/// The source: constants, then `sources` in order, unroll blocks expanded.
/// Panics on a malformed block or an unknown name: sources are compiled
/// into the binary, so that is a programming error caught by every test.
pub fn assemble(constants: &[(&str, u32)], sources: &[&str]) -> String {
    let mut out: String = constants.iter().map(|(name, value)| format!("const {name}: u32 = {value}u;\n")).collect();
    let lookup = |token: &str| -> u32 {
        token.parse().ok().or_else(|| constants.iter().find(|(n, _)| *n == token).map(|c| c.1)).unwrap_or_else(|| panic!("WGSL unroll: unknown constant {token:?}"))
    };
    for source in sources {
        expand(source.lines(), &lookup, &mut out);
    }
    out
}

/// `lines` with their unroll blocks expanded, appended to `out`; a
/// block's body (inner blocks included, to their matching `//#end`) is
/// substituted for each value and then expanded again.
fn expand<'a>(mut lines: impl Iterator<Item = &'a str>, lookup: &dyn Fn(&str) -> u32, out: &mut String) {
    while let Some(line) = lines.next() {
        let Some(spec) = line.trim().strip_prefix("//#unroll ") else {
            out.push_str(line);
            out.push('\n');
            continue;
        };
        let (var, count) = spec.split_once(' ').unwrap_or_else(|| panic!("WGSL unroll: {line:?} needs a variable and a count"));
        let mut depth = 0usize;
        let body: Vec<&str> = lines
            .by_ref()
            .take_while(|l| {
                match l.trim() {
                    t if t.starts_with("//#unroll ") => depth += 1,
                    "//#end" if depth == 0 => return false,
                    "//#end" => depth -= 1,
                    _ => {}
                }
                true
            })
            .collect();
        for i in 0..lookup(count.trim()) {
            let substituted: Vec<String> = body.iter().map(|l| substitute(l, var, i, lookup)).collect();
            expand(substituted.iter().map(String::as_str), lookup, out);
        }
    }
}

/// `{var}`, `{var/N}` and `{var%N}` in `line` with `var = i`.
fn substitute(line: &str, var: &str, i: u32, lookup: &dyn Fn(&str) -> u32) -> String {
    let mut out = String::with_capacity(line.len());
    let mut rest = line;
    while let Some(open) = rest.find('{') {
        let Some(close) = rest[open..].find('}').map(|c| open + c) else { break };
        let inner = &rest[open + 1..close];
        let value = if inner == var {
            Some(i)
        } else if let Some(n) = inner.strip_prefix(var).and_then(|s| s.strip_prefix('/')) {
            Some(i / lookup(n))
        } else {
            inner.strip_prefix(var).and_then(|s| s.strip_prefix('%')).map(|n| i % lookup(n))
        };
        out.push_str(&rest[..open]);
        match value {
            Some(v) => {
                out.push_str(&v.to_string());
                rest = &rest[close + 1..];
            }
            None => {
                // A WGSL brace: keep it and look on from the next character.
                out.push('{');
                rest = &rest[open + 1..];
            }
        }
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constants_come_first_and_blocks_expand() {
        let src = "fn f() {\n    //#unroll i N\n    if (c) { a{i} = x{i/W}[{i%W}]; }\n    //#end\n}\n";
        let got = assemble(&[("N", 3), ("W", 2)], &[src]);
        let want = "const N: u32 = 3u;\nconst W: u32 = 2u;\nfn f() {\n    if (c) { a0 = x0[0]; }\n    if (c) { a1 = x0[1]; }\n    if (c) { a2 = x1[0]; }\n}\n";
        assert_eq!(got, want);
    }

    #[test]
    fn nested_blocks_expand_with_both_variables() {
        let src = "//#unroll k 2\nlet x{k} = b{k};\n//#unroll r R\ns{k}_{r} += x{k} * a{r};\n//#end\n//#end\ndone;\n";
        let got = assemble(&[("R", 2)], &[src]);
        let want = "const R: u32 = 2u;\nlet x0 = b0;\ns0_0 += x0 * a0;\ns0_1 += x0 * a1;\nlet x1 = b1;\ns1_0 += x1 * a0;\ns1_1 += x1 * a1;\ndone;\n";
        assert_eq!(got, want);
    }
}
