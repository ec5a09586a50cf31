//! SVG of an [`Explanation`], laid out server-side with `layout-rs`, so that dashboards can
//! embed the drawing without Graphviz. Query nodes are blue, place nodes white; matched
//! nodes are amber in both graphs, agreeing query relations bold blue, correspondences
//! dashed and labelled with their similarity, and unmatched place objects drawn in grey.

use layout::backends::svg::SVGWriter;
use layout::core::base::Orientation;
use layout::core::color::Color;
use layout::core::geometry::{Point, get_size_for_str, pad_shape_scalar};
use layout::core::style::{LineStyleKind, StyleAttr};
use layout::std_shapes::shapes::{Arrow, Element, LineEndKind, ShapeKind};
use layout::topo::layout::VisualGraph;
use petgraph::visit::EdgeRef as _;

use super::Explanation;
use super::drawing::{DrawEdge, Side};
use crate::graph::SceneGraph;

const FONT_SIZE: usize = 14;
/// Phrases are wrapped at this many characters, so long ones do not make wide boxes.
const WRAP: usize = 24;

fn wrap(text: &str) -> String {
    let mut lines: Vec<String> = Vec::new();
    for word in text.split_whitespace() {
        match lines.last_mut() {
            Some(line) if line.chars().count() + 1 + word.chars().count() <= WRAP => {
                line.push(' ');
                line.push_str(word);
            }
            _ => lines.push(word.to_owned()),
        }
    }
    lines.join("\n")
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

impl Explanation {
    /// The drawing as a standalone SVG document, with a `<title>` naming what it shows.
    /// `None` if the layout engine failed on this graph (it panics on some inputs; the
    /// panic is contained here).
    pub fn to_svg(&self, query: &SceneGraph, place: &SceneGraph, title: &str) -> Option<String> {
        let g = self.side_by_side(query, place);
        let render = || {
            let mut vg = VisualGraph::new(Orientation::LeftToRight);
            let handles: Vec<_> = g
                .node_indices()
                .map(|ix| {
                    let n = &g[ix];
                    let text = wrap(&n.label);
                    let (line, width, fill) = match (n.side, n.matched) {
                        (_, true) => ("#92400e", 3, "#fde68a"),
                        (Side::Query, false) => ("#1e3a8a", 2, "#dbeafe"),
                        (Side::Place, false) => ("#9ca3af", 1, "#ffffff"),
                    };
                    let look = StyleAttr::new(
                        Color::fast(line),
                        width,
                        Some(Color::fast(fill)),
                        4,
                        FONT_SIZE,
                    );
                    let size = pad_shape_scalar(get_size_for_str(&text, FONT_SIZE), 15.);
                    vg.add_node(Element::create(
                        ShapeKind::new_box(&text),
                        look,
                        Orientation::LeftToRight,
                        Point::new(size.x, size.y),
                    ))
                })
                .collect();
            for e in g.edge_references() {
                // The layout engine does not take self-loops.
                if e.source() == e.target() {
                    continue;
                }
                let arrow = match e.weight() {
                    DrawEdge::Relation { label, matched } => {
                        let (color, width) = if *matched {
                            ("#1d4ed8", 3)
                        } else {
                            ("#4b5563", 1)
                        };
                        Arrow::new(
                            LineEndKind::None,
                            LineEndKind::Arrow,
                            LineStyleKind::Normal,
                            label,
                            &StyleAttr::new(Color::fast(color), width, None, 0, FONT_SIZE - 2),
                            &None,
                            &None,
                        )
                    }
                    DrawEdge::Correspondence(similarity) => Arrow::new(
                        LineEndKind::None,
                        LineEndKind::None,
                        LineStyleKind::Dashed,
                        &format!("{similarity:.2}"),
                        &StyleAttr::new(Color::fast("#92400e"), 2, None, 0, FONT_SIZE - 2),
                        &None,
                        &None,
                    ),
                };
                vg.add_edge(
                    arrow,
                    handles[e.source().index()],
                    handles[e.target().index()],
                );
            }
            let mut svg = SVGWriter::new();
            vg.do_it(false, false, false, &mut svg);
            svg.finalize()
        };
        let svg = std::panic::catch_unwind(std::panic::AssertUnwindSafe(render)).ok()?;
        // An accessible name for the drawing, as the first child of the root element.
        let open_end = svg
            .find("<svg")
            .and_then(|at| svg[at..].find('>').map(|e| at + e + 1))?;
        let mut out = String::with_capacity(svg.len() + 256);
        out.push_str(&svg[..open_end]);
        out.push_str(&format!(
            "\n<title>{}</title>\n<desc>{}</desc>",
            escape(title),
            escape(&self.summary)
        ));
        out.push_str(&svg[open_end..]);
        Some(out)
    }
}
