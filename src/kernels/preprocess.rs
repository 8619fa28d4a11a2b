//! The shader text preprocessor: `{{NAME}}` substitutions and `//@unroll` expansion.

/// Applies the `{{NAME}}` substitutions of a kernel variant, then expands `//@unroll N0 N1 ...`
/// lines: the line after one is repeated for every index tuple (i0 < N0, i1 < N1, ...), with `$0`,
/// `$1`, ... replaced by the indices and then every `[[a*b+c]]` replaced by its integer value. This is
/// register blocking without arrays, which some compilers (llvmpipe's among them) keep in memory.
pub fn preprocess(src: &str, defines: &[(&str, String)]) -> String {
    let mut s = src.to_string();
    for (k, v) in defines {
        s = s.replace(&format!("{{{{{k}}}}}"), v);
    }
    let mut out = String::with_capacity(s.len() * 2);
    let mut repeat: Option<Vec<usize>> = None;
    for line in s.lines() {
        if let Some(n) = line.trim().strip_prefix("//@unroll ") {
            let dims = n
                .split_whitespace()
                .map(|d| d.trim_end_matches('u').parse().expect("//@unroll count"))
                .collect();
            repeat = Some(dims);
            continue;
        }
        match repeat.take() {
            Some(dims) => {
                let total: usize = dims.iter().product();
                for flat in 0..total {
                    let mut l = line.to_string();
                    let mut rem = flat;
                    for (k, &d) in dims.iter().enumerate().rev() {
                        l = l.replace(&format!("${k}"), &(rem % d).to_string());
                        rem /= d;
                    }
                    out.push_str(&eval_brackets(&l));
                    out.push('\n');
                }
            }
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    out
}

/// Replaces `[[expr]]` (integers joined by `+` and `*`) by its value.
fn eval_brackets(line: &str) -> String {
    let mut out = String::new();
    let mut rest = line;
    while let Some(a) = rest.find("[[") {
        let b = rest[a..].find("]]").expect("unclosed [[") + a;
        out.push_str(&rest[..a]);
        let v: i64 = rest[a + 2..b]
            .split('+')
            .map(|t| {
                t.split('*')
                    .map(|f| f.trim().parse::<i64>().expect("[[int expr]]"))
                    .product::<i64>()
            })
            .sum();
        out.push_str(&v.to_string());
        rest = &rest[b + 2..];
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn substitutes_every_occurrence() {
        let s = preprocess(
            "a {{X}} b {{X}} {{Y}}\n",
            &[("X", "1".into()), ("Y", "two".into())],
        );
        assert_eq!(s, "a 1 b 1 two\n");
    }

    #[test]
    fn unrolls_the_next_line_over_every_index_tuple() {
        let s = preprocess("x\n//@unroll 2 3u\nv$0$1 = [[$0*3+$1]];\ny\n", &[]);
        let want: Vec<String> = (0..2)
            .flat_map(|i| (0..3).map(move |j| format!("v{i}{j} = {};", i * 3 + j)))
            .collect();
        assert_eq!(s, format!("x\n{}\ny\n", want.join("\n")));
    }

    #[test]
    fn a_define_can_set_an_unroll_count() {
        let s = preprocess("//@unroll {{N}}\nf($0);\n", &[("N", "3".into())]);
        assert_eq!(s, "f(0);\nf(1);\nf(2);\n");
    }

    #[test]
    fn brackets_evaluate_sums_of_products() {
        assert_eq!(eval_brackets("a[[2*3+4]]b[[7]]c[[1*2*3+0+5]]"), "a10b7c11");
        assert_eq!(eval_brackets("no brackets"), "no brackets");
    }
}
