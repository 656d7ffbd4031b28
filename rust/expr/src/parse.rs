//! Lexer and recursive-descent parser. Names are resolved while parsing, so the graph
//! holds only literals, variables and operations. Errors carry a 0-based character
//! (not byte) position; nothing here can panic on any input string, and nesting is
//! bounded so that recursion cannot overflow the stack.

use std::collections::HashMap;

use super::graph::{Bin, Graph, Id, Un, Var};

/// Deepest nesting of parentheses, unary signs, powers and calls (Python's own parser
/// stops at 200 parentheses). A level takes about 1 KB of stack in a debug build, so
/// the recursion stays far inside a 2 MB thread stack.
pub(crate) const MAX_DEPTH: usize = 200;

/// A parse error: message and 0-based character position.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ParseError {
    pub(crate) message: String,
    pub(crate) position: usize,
}

fn err<T>(message: impl Into<String>, position: usize) -> Result<T, ParseError> {
    Err(ParseError { message: message.into(), position })
}

/// The functions of the grammar.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Func {
    Un(Un),
    Bin(Bin),
}

/// Function names and their operations. Names listed here may not be user names.
pub(crate) const FUNCTIONS: [(&str, Func); 12] = [
    ("sin", Func::Un(Un::Sin)),
    ("cos", Func::Un(Un::Cos)),
    ("tan", Func::Un(Un::Tan)),
    ("exp", Func::Un(Un::Exp)),
    ("log", Func::Un(Un::Log)),
    ("sqrt", Func::Un(Un::Sqrt)),
    ("abs", Func::Un(Un::Abs)),
    ("tanh", Func::Un(Un::Tanh)),
    ("atan2", Func::Bin(Bin::Atan2)),
    ("min", Func::Bin(Bin::Min)),
    ("max", Func::Bin(Bin::Max)),
    ("pow", Func::Bin(Bin::Pow)),
];

/// What a name stands for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Symbol {
    Var(Var),
    Const(f64),
    Func(Func),
}

/// Which expression is parsed: decides which variables are allowed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Context {
    /// f and B: states, parameters, k, t.
    StateDependent,
    /// A: parameters, k, t.
    OutputMatrix,
}

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Name(String),
    Plus,
    Minus,
    Star,
    Slash,
    Pow,
    LParen,
    RParen,
    Comma,
}

fn describe(t: &Tok) -> String {
    match t {
        Tok::Num(v) => format!("number {v}"),
        Tok::Name(n) => format!("name '{n}'"),
        Tok::Plus => "'+'".into(),
        Tok::Minus => "'-'".into(),
        Tok::Star => "'*'".into(),
        Tok::Slash => "'/'".into(),
        Tok::Pow => "'**'".into(),
        Tok::LParen => "'('".into(),
        Tok::RParen => "')'".into(),
        Tok::Comma => "','".into(),
    }
}

fn lex(src: &str) -> Result<(Vec<(Tok, usize)>, usize), ParseError> {
    let chars: Vec<char> = src.chars().collect();
    let mut toks = Vec::new();
    let mut i = 0;
    let at = |j: usize| chars.get(j).copied();
    while let Some(c) = at(i) {
        let start = i;
        let tok = match c {
            // Python's whitespace between tokens; a line break anywhere, as inside
            // Python's parentheses. Unicode spaces (U+00A0, ...) are refused, as Python does.
            ' ' | '\t' | '\x0c' | '\n' | '\r' => {
                i += 1;
                continue;
            }
            '+' => Tok::Plus,
            '-' => Tok::Minus,
            '*' if at(i + 1) == Some('*') => {
                i += 1;
                Tok::Pow
            }
            '*' => Tok::Star,
            '/' if at(i + 1) == Some('/') => return err("unsupported operator '//' (floor division)", i),
            '/' => Tok::Slash,
            '(' => Tok::LParen,
            ')' => Tok::RParen,
            ',' => Tok::Comma,
            '^' => return err("unexpected character '^' (use ** for powers)", i),
            '%' => return err("unsupported operator '%'", i),
            c if c.is_ascii_digit() || (c == '.' && at(i + 1).is_some_and(|d| d.is_ascii_digit())) => {
                while at(i).is_some_and(|d| d.is_ascii_digit()) {
                    i += 1;
                }
                if at(i) == Some('.') {
                    i += 1;
                    while at(i).is_some_and(|d| d.is_ascii_digit()) {
                        i += 1;
                    }
                }
                if matches!(at(i), Some('e' | 'E')) {
                    let mut j = i + 1;
                    if matches!(at(j), Some('+' | '-')) {
                        j += 1;
                    }
                    if !at(j).is_some_and(|d| d.is_ascii_digit()) {
                        let text: String = chars[start..j.min(chars.len())].iter().collect();
                        return err(format!("malformed number '{text}' (exponent without digits)"), start);
                    }
                    while at(j).is_some_and(|d| d.is_ascii_digit()) {
                        j += 1;
                    }
                    i = j;
                }
                let text: String = chars[start..i].iter().collect();
                let value: f64 = match text.parse() {
                    Ok(v) => v,
                    Err(_) => return err(format!("malformed number '{text}'"), start),
                };
                if !value.is_finite() {
                    return err(format!("number '{text}' is too large for f64"), start);
                }
                toks.push((Tok::Num(value), start));
                continue;
            }
            c if c.is_ascii_alphabetic() || c == '_' => {
                while at(i).is_some_and(|d| d.is_ascii_alphanumeric() || d == '_') {
                    i += 1;
                }
                toks.push((Tok::Name(chars[start..i].iter().collect()), start));
                continue;
            }
            other if other.is_ascii() => return err(format!("unexpected character {other:?}"), i),
            other => return err(format!("unexpected character {other:?} (U+{:04X}, not ASCII)", u32::from(other)), i),
        };
        toks.push((tok, start));
        i += 1;
    }
    Ok((toks, chars.len()))
}

/// Parses one expression into `graph`. `names` maps user names, built-in variables and
/// functions to symbols; `inputs` are names the expression may not use (u enters
/// through B).
pub(crate) fn parse(
    src: &str,
    graph: &mut Graph,
    names: &HashMap<String, Symbol>,
    context: Context,
    state_names: &[String],
    input_names: &[String],
) -> Result<Id, ParseError> {
    let (toks, end) = lex(src)?;
    if toks.is_empty() {
        return err("empty expression", 0);
    }
    let mut p = Parser { toks, pos: 0, end, graph, names, context, state_names, input_names, depth: 0 };
    let id = p.expr()?;
    match p.toks.get(p.pos) {
        None => Ok(id),
        Some((Tok::RParen, at)) => err("unmatched ')'", *at),
        Some((t, at)) => err(format!("unexpected {} after a complete expression", describe(t)), *at),
    }
}

struct Parser<'a> {
    toks: Vec<(Tok, usize)>,
    pos: usize,
    end: usize,
    graph: &'a mut Graph,
    names: &'a HashMap<String, Symbol>,
    context: Context,
    state_names: &'a [String],
    input_names: &'a [String],
    depth: usize,
}

impl Parser<'_> {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos).map(|(t, _)| t)
    }

    fn here(&self) -> usize {
        self.toks.get(self.pos).map_or(self.end, |(_, p)| *p)
    }

    fn enter(&mut self) -> Result<(), ParseError> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            return err(format!("expression nested too deeply (more than {MAX_DEPTH} levels)"), self.here());
        }
        Ok(())
    }

    /// expr := term (('+' | '-') term)*
    fn expr(&mut self) -> Result<Id, ParseError> {
        let mut acc = self.term()?;
        loop {
            let op = match self.peek() {
                Some(Tok::Plus) => Bin::Add,
                Some(Tok::Minus) => Bin::Sub,
                _ => return Ok(acc),
            };
            self.pos += 1;
            let rhs = self.term()?;
            acc = self.graph.bin(op, acc, rhs);
        }
    }

    /// term := unary (('*' | '/') unary)*
    fn term(&mut self) -> Result<Id, ParseError> {
        let mut acc = self.unary()?;
        loop {
            let op = match self.peek() {
                Some(Tok::Star) => Bin::Mul,
                Some(Tok::Slash) => Bin::Div,
                _ => return Ok(acc),
            };
            self.pos += 1;
            let rhs = self.unary()?;
            acc = self.graph.bin(op, acc, rhs);
        }
    }

    /// unary := ('+' | '-') unary | power
    ///
    /// Every recursion (parentheses, calls, exponents, signs) passes through here once,
    /// so the depth counted here bounds the stack.
    fn unary(&mut self) -> Result<Id, ParseError> {
        self.enter()?;
        let out = match self.peek() {
            Some(Tok::Minus) => {
                self.pos += 1;
                let a = self.unary()?;
                Ok(self.graph.un(Un::Neg, a))
            }
            Some(Tok::Plus) => {
                self.pos += 1;
                self.unary()
            }
            _ => self.power(),
        };
        self.depth -= 1;
        out
    }

    /// power := atom ['**' unary]   (right-associative; binds tighter than a unary
    /// sign on its left, looser than one on its right, as in Python)
    fn power(&mut self) -> Result<Id, ParseError> {
        let base = self.atom()?;
        if self.peek() == Some(&Tok::Pow) {
            self.pos += 1;
            let exponent = self.unary()?;
            return Ok(self.graph.bin(Bin::Pow, base, exponent));
        }
        Ok(base)
    }

    /// atom := number | name | name '(' args ')' | '(' expr ')'
    fn atom(&mut self) -> Result<Id, ParseError> {
        let at = self.here();
        let Some((tok, _)) = self.toks.get(self.pos).cloned() else {
            return err("unexpected end of expression", self.end);
        };
        self.pos += 1;
        match tok {
            Tok::Num(v) => Ok(self.graph.konst(v)),
            Tok::LParen => {
                let inner = self.expr()?;
                match self.peek() {
                    Some(Tok::RParen) => {
                        self.pos += 1;
                        Ok(inner)
                    }
                    None => err("unclosed '('", at),
                    Some(t) => err(format!("expected ')' or an operator, found {}", describe(t)), self.here()),
                }
            }
            Tok::Name(name) => self.name(&name, at),
            other => err(format!("unexpected {}", describe(&other)), at),
        }
    }

    fn name(&mut self, name: &str, at: usize) -> Result<Id, ParseError> {
        let called = self.peek() == Some(&Tok::LParen);
        let sym = self.names.get(name).copied();
        match (sym, called) {
            (Some(Symbol::Func(f)), true) => self.call(name, f, at),
            (Some(Symbol::Func(_)), false) => err(format!("'{name}' is a function; call it as {name}(...)"), at),
            (Some(_), true) => err(format!("'{name}' is not a function"), at),
            (None, true) => err(format!("unknown function '{name}'"), at),
            (None, false) => err(format!("unknown name '{name}'"), at),
            (Some(Symbol::Const(v)), false) => Ok(self.graph.konst(v)),
            (Some(Symbol::Var(v)), false) => match (v, self.context) {
                (Var::Input(i), _) => err(
                    format!(
                        "input '{}' cannot appear in an expression (u enters through B)",
                        self.input_names.get(i as usize).map_or(name, |s| s.as_str())
                    ),
                    at,
                ),
                (Var::State(i), Context::OutputMatrix) => err(
                    format!(
                        "state '{}' is not allowed in A (A(k) may depend only on k, t and parameters)",
                        self.state_names.get(i as usize).map_or(name, |s| s.as_str())
                    ),
                    at,
                ),
                _ => Ok(self.graph.var(v)),
            },
        }
    }

    /// A call: the '(' is the current token.
    fn call(&mut self, name: &str, f: Func, at: usize) -> Result<Id, ParseError> {
        self.pos += 1; // '('
        let mut args = Vec::new();
        if self.peek() != Some(&Tok::RParen) {
            loop {
                args.push(self.expr()?);
                match self.peek() {
                    Some(Tok::Comma) => self.pos += 1,
                    Some(Tok::RParen) => break,
                    None => return err(format!("unclosed '(' of {name}(...)"), at),
                    Some(t) => return err(format!("expected ',' or ')' in {name}(...), found {}", describe(t)), self.here()),
                }
            }
        }
        self.pos += 1; // ')'
        let want = match f {
            Func::Un(_) => 1,
            Func::Bin(_) => 2,
        };
        if args.len() != want {
            let plural = if want == 1 { "" } else { "s" };
            return err(format!("{name}() takes {want} argument{plural}, got {}", args.len()), at);
        }
        Ok(match f {
            Func::Un(op) => self.graph.un(op, args[0]),
            Func::Bin(op) => self.graph.bin(op, args[0], args[1]),
        })
    }
}
