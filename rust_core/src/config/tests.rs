//! The schema machinery on a small configuration of every kind of field.

use super::*;

choice! {
    /// A test choice.
    pub enum Colour { Red = "red": "warm", Blue = "blue": "cold" }
}

config! {
    /// Inner.
    pub struct Inner {
        /// A gain.
        gain: f64 = 2.0 => "V", Positive;
    }
}

fn inner_check(c: &Outer) -> Result<(), ConfigError> {
    if c.n > 5 && c.flag {
        Err(ConfigError::new("n", "must be <= 5 when flag is set"))
    } else {
        Ok(())
    }
}

config! {
    /// Outer.
    #[cross_check(inner_check)]
    pub struct Outer {
        /// A count.
        n: u32 = 3 => "", Range(1.0, 10.0);
        /// On or off.
        flag: bool = true => "", Any;
        /// Colour.
        colour: Colour = Colour::Blue => "", Any;
        /// Some numbers,
        /// over two lines.
        xs: Vec<f64> = vec![1.0] => "rad", Any, len 1..=3;
        /// Maybe.
        maybe: Option<f64> = None => "s", NonNegative;
        /// Nested.
        inner: Inner = Inner::default() => "", Any;
        /// Flattened.
        flat: Inner = Inner { gain: 3.0 } => flatten;
    }
}

#[test]
fn defaults_validation_and_paths() {
    let mut c = Outer::default();
    assert_eq!(c.colour, Colour::Blue);
    validate(&c).unwrap();
    c.inner.gain = -1.0;
    let e = validate(&c).unwrap_err();
    assert_eq!(e.field, "inner.gain");
    c.inner.gain = 1.0;
    c.xs = vec![];
    assert_eq!(validate(&c).unwrap_err().field, "xs");
    c.xs = vec![f64::NAN];
    assert!(validate(&c).unwrap_err().reason.contains("finite"));
    c.xs = vec![0.0];
    c.n = 7;
    assert_eq!(validate(&c).unwrap_err().field, "n");
    c.n = 11;
    assert!(validate(&c).unwrap_err().reason.contains("[1, 10]"));
    c.n = 2;
    c.maybe = Some(-1.0);
    assert_eq!(validate(&c).unwrap_err().field, "maybe");
    c.maybe = None;
    c.flat.gain = 0.0;
    assert_eq!(validate(&c).unwrap_err().field, "gain");
}

#[test]
fn the_schema_lists_every_field_with_its_default() {
    let s = schema::<Outer>();
    let paths: Vec<&str> = s.iter().map(|e| e.path.as_str()).collect();
    assert_eq!(
        paths,
        [
            "n",
            "flag",
            "colour",
            "xs",
            "maybe",
            "inner",
            "inner.gain",
            "gain"
        ]
    );
    assert_eq!(s[2].default, Value::Text("blue"));
    assert_eq!(s[3].meta.doc(), "Some numbers, over two lines.");
    assert!(s[4].optional && s[4].default == Value::None);
    assert_eq!(s[7].default, Value::Real(3.0));
    assert_eq!(Colour::from_name("red"), Some(Colour::Red));
}

#[test]
fn flat_rows_round_trip_and_name_every_scalar() {
    let mut c = Outer {
        maybe: Some(4.0),
        xs: vec![1.0, 2.0],
        ..Outer::default()
    };
    c.inner.gain = 7.0;
    let rows = flat_rows(&c, "u.");
    let names: Vec<&str> = rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "u.n",
            "u.flag",
            "u.colour",
            "u.xs.n",
            "u.xs[1]",
            "u.xs[2]",
            "u.xs[3]",
            "u.maybe.given",
            "u.maybe",
            "u.inner.gain",
            "u.gain"
        ]
    );
    let values: Vec<f64> = rows.iter().map(|r| r.value).collect();
    assert_eq!(from_flat::<Outer>(&values, "u.").unwrap(), c);
    let mut bad = values.clone();
    bad[1] = 0.5;
    assert_eq!(from_flat::<Outer>(&bad, "u.").unwrap_err().field, "u.flag");
    bad = values.clone();
    bad[9] = -1.0;
    assert_eq!(
        from_flat::<Outer>(&bad, "u.").unwrap_err().field,
        "u.inner.gain"
    );
}

#[test]
fn fields_are_set_by_path() {
    let mut c = Outer::default();
    set_path(&mut c, "inner.gain", &[5.0]).unwrap();
    set_path(&mut c, "xs[0]", &[7.0]).unwrap();
    set_path(&mut c, "maybe", &[2.0]).unwrap();
    set_path(&mut c, "gain", &[9.0]).unwrap();
    set_path(&mut c, "flag", &[0.0]).unwrap();
    assert_eq!(
        (c.inner.gain, c.xs[0], c.maybe, c.flat.gain, c.flag),
        (5.0, 7.0, Some(2.0), 9.0, false)
    );
    assert!(set_path(&mut c, "n", &[1.5]).is_err());
    assert!(set_path(&mut c, "xs[3]", &[1.0]).is_err());
    assert_eq!(
        set_path(&mut c, "nope", &[1.0]).unwrap_err().reason,
        "no such field"
    );
    assert!(set_path(&mut c, "colour", &[1.0]).is_err());
}
