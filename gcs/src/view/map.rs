//! The field as a map: the page draws a latitude/longitude grid with a scale bar about the
//! local frame's home, and, when given a tile server (`--tiles URL_TEMPLATE`), raster map
//! tiles under the vehicles: standard XYZ ("slippy map") tiles in Web Mercator, 256 pixels,
//! `{z}/{x}/{y}` as OpenStreetMap numbers them. No tile server is contacted without
//! `--tiles`; with it, the page's Content-Security-Policy lets images come from the
//! template's origin only.

use anyhow::bail;

/// A checked tile URL template.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tiles {
    template: String,
    origin: String,
}

impl Tiles {
    /// Checks `template`: `http://` or `https://`, a host (and port) of plain characters, and
    /// `{z}`, `{x}` and `{y}` each once, after the host.
    pub fn parse(template: &str) -> anyhow::Result<Tiles> {
        let t = template.trim();
        let bad = |why: &str| -> anyhow::Result<Tiles> {
            bail!(
                "--tiles {template:?}: {why}; expected an http or https URL with {{z}}, {{x}} \
                 and {{y}}, e.g. http://127.0.0.1:8081/{{z}}/{{x}}/{{y}}.png"
            )
        };
        let Some((scheme, rest)) = t.split_once("://") else {
            return bad("no scheme");
        };
        if !(scheme.eq_ignore_ascii_case("http") || scheme.eq_ignore_ascii_case("https")) {
            return bad(&format!("scheme {scheme:?} is neither http nor https"));
        }
        let host = rest.split('/').next().unwrap_or_default();
        if host.is_empty() {
            return bad("no host");
        }
        let plain = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '[' | ']');
        if !host.chars().all(plain) {
            return bad(&format!("host {host:?} has characters other than letters, digits, '.', '-', ':' and brackets"));
        }
        if t.chars().any(|c| {
            c.is_whitespace()
                || c.is_control()
                || matches!(c, '"' | '\'' | ';' | ',' | '\\' | '<' | '>')
        }) {
            return bad("it has spaces, quotes or separators");
        }
        let path = &rest[host.len()..];
        for key in ["{z}", "{x}", "{y}"] {
            match path.matches(key).count() {
                1 => {}
                0 => return bad(&format!("no {key}")),
                _ => return bad(&format!("{key} more than once")),
            }
        }
        Ok(Tiles {
            template: t.to_string(),
            origin: format!(
                "{}://{}",
                scheme.to_ascii_lowercase(),
                host.to_ascii_lowercase()
            ),
        })
    }

    /// The template as given.
    pub fn template(&self) -> &str {
        &self.template
    }

    /// `scheme://host[:port]`, for the page's Content-Security-Policy.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// The URL of tile `z`/`x`/`y`.
    pub fn url(&self, z: u32, x: u32, y: u32) -> String {
        self.template
            .replace("{z}", &z.to_string())
            .replace("{x}", &x.to_string())
            .replace("{y}", &y.to_string())
    }
}

/// The XYZ tile (x, y) holding latitude `lat`, longitude `lon` [deg] at zoom `z` (Web
/// Mercator, as the page computes it).
pub fn tile_of(lat: f64, lon: f64, z: u32) -> (u32, u32) {
    let n = f64::from(1u32 << z);
    let x = ((lon + 180.0) / 360.0 * n).floor();
    let r = lat.to_radians();
    let y = ((1.0 - r.tan().asinh() / std::f64::consts::PI) / 2.0 * n).floor();
    (x.clamp(0.0, n - 1.0) as u32, y.clamp(0.0, n - 1.0) as u32)
}

/// The page's Content-Security-Policy: everything from the server itself, images also from
/// the tile server when there is one.
pub fn content_security_policy(tiles: Option<&str>) -> String {
    let img = match tiles.and_then(|t| Tiles::parse(t).ok()) {
        Some(t) => format!("img-src 'self' {}; ", t.origin()),
        None => String::new(),
    };
    format!(
        "default-src 'self'; {img}script-src 'unsafe-inline'; style-src 'unsafe-inline'; \
         form-action 'none'; frame-ancestors 'none'"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_template_needs_http_a_host_and_z_x_y() {
        let t = Tiles::parse("http://127.0.0.1:8081/{z}/{x}/{y}.png").unwrap();
        assert_eq!(t.origin(), "http://127.0.0.1:8081");
        assert_eq!(t.url(3, 4, 5), "http://127.0.0.1:8081/3/4/5.png");
        let t = Tiles::parse("https://Tile.Example.org/osm/{z}/{x}/{y}.png?k=1").unwrap();
        assert_eq!(t.origin(), "https://tile.example.org");
        for (bad, says) in [
            ("ftp://h/{z}/{x}/{y}", "neither http nor https"),
            ("127.0.0.1/{z}/{x}/{y}", "no scheme"),
            ("http:///{z}/{x}/{y}", "no host"),
            ("http://h/{z}/{x}.png", "no {y}"),
            ("http://h/{z}/{z}/{x}/{y}", "{z} more than once"),
            ("http://{z}.h/{x}/{y}", "characters other than"),
            ("http://h/{z}/{x}/{y} ; script-src *", "spaces, quotes"),
            ("http://h/{z}/{x}/{y}'", "spaces, quotes"),
        ] {
            let e = Tiles::parse(bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("--tiles"), "{bad}: {e}");
        }
    }

    #[test]
    fn tiles_are_numbered_as_openstreetmap_numbers_them() {
        // Zoom 0 is one tile; (0, 0) at zoom 1 is the north-west quarter.
        assert_eq!(tile_of(10.0, 10.0, 0), (0, 0));
        assert_eq!(tile_of(10.0, -10.0, 1), (0, 0));
        assert_eq!(tile_of(-10.0, 10.0, 1), (1, 1));
        // ArduPilot SITL's home (CMAC, Canberra) at zoom 17, from the formula by hand:
        // x = floor((149.165230 + 180) / 360 * 2^17), y from the Mercator latitude.
        let (x, y) = tile_of(-35.363261, 149.165230, 17);
        assert_eq!(
            x,
            ((149.165230 + 180.0) / 360.0 * 131072.0f64).floor() as u32
        );
        let r = (-35.363261f64).to_radians();
        let yy = (1.0 - (r.tan() + 1.0 / r.cos()).ln() / std::f64::consts::PI) / 2.0 * 131072.0;
        assert_eq!(y, yy.floor() as u32);
    }

    #[test]
    fn images_come_from_the_tile_server_only_when_there_is_one() {
        let none = content_security_policy(None);
        assert!(!none.contains("img-src"), "{none}");
        assert!(none.contains("default-src 'self'"), "{none}");
        let with = content_security_policy(Some("http://127.0.0.1:9/{z}/{x}/{y}.png"));
        assert!(
            with.contains("img-src 'self' http://127.0.0.1:9;"),
            "{with}"
        );
    }
}
