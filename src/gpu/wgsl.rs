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
//! replaced, `N` a number or a constant's name. Blocks do not nest.

/// The source: constants, then `sources` in order, unroll blocks expanded.
/// Panics on a malformed block or an unknown name: sources are compiled
/// into the binary, so that is a programming error caught by every test.
pub fn assemble(constants: &[(&str, u32)], sources: &[&str]) -> String {
    let mut out: String = constants.iter().map(|(name, value)| format!("const {name}: u32 = {value}u;\n")).collect();
    let lookup = |token: &str| -> u32 {
        token.parse().ok().or_else(|| constants.iter().find(|(n, _)| *n == token).map(|c| c.1)).unwrap_or_else(|| panic!("WGSL unroll: unknown constant {token:?}"))
    };
    for source in sources {
        let mut lines = source.lines();
        while let Some(line) = lines.next() {
            let Some(spec) = line.trim().strip_prefix("//#unroll ") else {
                out.push_str(line);
                out.push('\n');
                continue;
            };
            let (var, count) = spec.split_once(' ').unwrap_or_else(|| panic!("WGSL unroll: {line:?} needs a variable and a count"));
            let body: Vec<&str> = lines.by_ref().take_while(|l| l.trim() != "//#end").collect();
            for i in 0..lookup(count.trim()) {
                for l in &body {
                    out.push_str(&substitute(l, var, i, &lookup));
                    out.push('\n');
                }
            }
        }
    }
    out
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
}
