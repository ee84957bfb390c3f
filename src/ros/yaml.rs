//! ROS 2 parameter files (`node: ros__parameters: ...`).
//!
//! These files use a small part of YAML: block maps by indentation, scalars and flow
//! lists. That part is parsed here, strictly (anything else is an error with a line
//! number), so that the node needs no general YAML dependency.

use ros2_client::ParameterValue;
use std::path::Path;

/// Why a parameter file was refused.
#[derive(Debug, thiserror::Error)]
pub enum YamlError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line is outside the accepted subset or inconsistent.
    #[error("line {line}: {reason}")]
    Syntax {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

/// The parameters of the nodes a file names: `(node key, [(dotted name, value)])`.
pub type NodeParamSets = Vec<(String, Vec<(String, ParameterValue)>)>;

/// Reads a parameter file.
pub fn load_file(path: &Path) -> Result<NodeParamSets, YamlError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| YamlError::Io { path: path.display().to_string(), source })?;
    parse(&text)
}

/// Strips a `#` comment that is not inside quotes.
fn strip_comment(line: &str) -> &str {
    let mut quote: Option<char> = None;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (None, '\'' | '"') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '#') if i == 0 || line[..i].ends_with([' ', '\t']) => return &line[..i],
            _ => {}
        }
    }
    line
}

/// Parses a parameter file's text.
pub fn parse(text: &str) -> Result<NodeParamSets, YamlError> {
    // Flatten the block maps into (path of keys, value) while tracking indentation.
    let mut stack: Vec<(usize, String)> = Vec::new();
    let mut leaves: Vec<(Vec<String>, ParameterValue, usize)> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let err = |reason: String| YamlError::Syntax { line: line_no, reason };
        let line = strip_comment(raw).trim_end();
        if line.trim().is_empty() || line.trim() == "---" {
            continue;
        }
        if line.contains('\t') {
            return Err(err("tabs are not allowed for indentation".into()));
        }
        let indent = line.len() - line.trim_start().len();
        let body = line.trim_start();
        if body.starts_with("- ") || body == "-" {
            return Err(err("block lists are not supported; use [a, b]".into()));
        }
        let (key, rest) = split_key(body).ok_or_else(|| err(format!("expected `key: value`, got {body:?}")))?;
        while stack.last().is_some_and(|(ind, _)| *ind >= indent) {
            stack.pop();
        }
        if rest.is_empty() {
            stack.push((indent, key));
        } else {
            let mut path: Vec<String> = stack.iter().map(|(_, k)| k.clone()).collect();
            path.push(key);
            leaves.push((path, parse_value(rest).map_err(err)?, line_no));
        }
    }
    let mut out: NodeParamSets = Vec::new();
    for (path, value, line) in leaves {
        let pos = path.iter().position(|k| k == "ros__parameters").ok_or(YamlError::Syntax {
            line,
            reason: "parameter not under `<node>: ros__parameters:`".into(),
        })?;
        if pos == 0 || pos + 1 >= path.len() {
            return Err(YamlError::Syntax { line, reason: "expected `<node>: ros__parameters: name: value`".into() });
        }
        let node = path[..pos].join("/");
        let name = path[pos + 1..].join(".");
        match out.iter_mut().find(|(n, _)| *n == node) {
            Some((_, v)) => v.push((name, value)),
            None => out.push((node, vec![(name, value)])),
        }
    }
    Ok(out)
}

/// Splits `key: rest` (the key may be quoted); `rest` is empty for a nested map.
fn split_key(body: &str) -> Option<(String, &str)> {
    let (key, rest) = if let Some(q) = body.strip_prefix(['"', '\'']) {
        let quote = body.chars().next()?;
        let end = q.find(quote)?;
        let rest = q[end + 1..].strip_prefix(':')?;
        (q[..end].to_string(), rest)
    } else {
        let i = body.find(": ").or_else(|| body.strip_suffix(':').map(|s| s.len()))?;
        (body[..i].trim().to_string(), &body[i + 1..])
    };
    if key.is_empty() {
        return None;
    }
    Some((key, rest.trim()))
}

fn parse_scalar(s: &str) -> Result<ParameterValue, String> {
    let s = s.trim();
    if let Some(q) = s.strip_prefix('"').and_then(|r| r.strip_suffix('"')) {
        return Ok(ParameterValue::String(q.replace("\\\"", "\"")));
    }
    if let Some(q) = s.strip_prefix('\'').and_then(|r| r.strip_suffix('\'')) {
        return Ok(ParameterValue::String(q.replace("''", "'")));
    }
    if s.starts_with(['"', '\'']) {
        return Err(format!("unterminated quote in {s:?}"));
    }
    Ok(match s {
        "true" | "True" | "TRUE" => ParameterValue::Boolean(true),
        "false" | "False" | "FALSE" => ParameterValue::Boolean(false),
        _ => {
            if let Ok(i) = s.parse::<i64>() {
                ParameterValue::Integer(i)
            } else if let Ok(f) = s.parse::<f64>().map_err(|_| ()).and_then(|f| {
                // Plain words like "inf"/"nan" stay strings unless spelled the YAML way.
                if s.chars().any(|c| c.is_ascii_digit()) { Ok(f) } else { Err(()) }
            }) {
                ParameterValue::Double(f)
            } else if matches!(s, ".inf" | "+.inf") {
                ParameterValue::Double(f64::INFINITY)
            } else if s == "-.inf" {
                ParameterValue::Double(f64::NEG_INFINITY)
            } else {
                ParameterValue::String(s.to_string())
            }
        }
    })
}

/// Parses a scalar or a flow list of one element type.
pub fn parse_value(s: &str) -> Result<ParameterValue, String> {
    let s = s.trim();
    let Some(inner) = s.strip_prefix('[') else {
        if s.starts_with('{') {
            return Err("flow maps are not supported".into());
        }
        return parse_scalar(s);
    };
    let inner = inner.strip_suffix(']').ok_or_else(|| format!("unterminated list {s:?}"))?;
    let items: Vec<ParameterValue> = if inner.trim().is_empty() {
        Vec::new()
    } else {
        inner.split(',').map(parse_scalar).collect::<Result<_, _>>()?
    };
    macro_rules! all {
        ($variant:ident, $array:ident) => {
            items
                .iter()
                .map(|v| if let ParameterValue::$variant(x) = v { Some(x.clone()) } else { None })
                .collect::<Option<Vec<_>>>()
                .map(ParameterValue::$array)
        };
    }
    if items.is_empty() {
        return Ok(ParameterValue::StringArray(Vec::new()));
    }
    all!(Boolean, BooleanArray)
        .or_else(|| all!(Integer, IntegerArray))
        .or_else(|| {
            // Integers mixed with doubles are doubles, as rclcpp reads them.
            items
                .iter()
                .map(|v| match v {
                    ParameterValue::Double(x) => Some(*x),
                    ParameterValue::Integer(x) => Some(*x as f64),
                    _ => None,
                })
                .collect::<Option<Vec<_>>>()
                .map(ParameterValue::DoubleArray)
        })
        .or_else(|| all!(String, StringArray))
        .ok_or_else(|| format!("list elements of mixed types in {s:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_nested_parameters_of_several_nodes() {
        let text = "\
# comment
georef_refiner:
  ros__parameters:
    iterations: 4   # steps
    model_path: \"config/models/a b.safetensors\"
    frame_policy: latest
    ratio: 0.5
    priors:
      mug: config/priors/mug.ply
    list: [1, 2, 3]
    names: ['a', b]
/**:
  ros__parameters:
    use_sim_time: false
";
        let sets = parse(text).unwrap();
        assert_eq!(sets.len(), 2);
        let (node, params) = &sets[0];
        assert_eq!(node, "georef_refiner");
        let get = |n: &str| params.iter().find(|(k, _)| k == n).map(|(_, v)| v.clone());
        assert_eq!(get("iterations"), Some(ParameterValue::Integer(4)));
        assert_eq!(get("model_path"), Some(ParameterValue::String("config/models/a b.safetensors".into())));
        assert_eq!(get("frame_policy"), Some(ParameterValue::String("latest".into())));
        assert_eq!(get("ratio"), Some(ParameterValue::Double(0.5)));
        assert_eq!(get("priors.mug"), Some(ParameterValue::String("config/priors/mug.ply".into())));
        assert_eq!(get("list"), Some(ParameterValue::IntegerArray(vec![1, 2, 3])));
        assert_eq!(get("names"), Some(ParameterValue::StringArray(vec!["a".into(), "b".into()])));
        assert_eq!(sets[1].0, "/**");
        assert_eq!(sets[1].1, vec![("use_sim_time".to_string(), ParameterValue::Boolean(false))]);
    }

    #[test]
    fn refuses_what_it_does_not_understand() {
        assert!(parse("a:\n  - x\n").is_err());
        assert!(parse("a:\n  ros__parameters:\n    b: [1, x]\n").is_err());
        assert!(parse("iterations: 3\n").is_err());
        assert!(parse("a:\n\tros__parameters:\n").is_err());
        assert!(parse("just text\n").is_err());
    }
}
