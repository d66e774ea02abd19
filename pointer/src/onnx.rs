//! A minimal ONNX writer: the protobuf wire format by hand for the few messages a
//! convolutional graph needs (ModelProto, GraphProto, NodeProto, AttributeProto, TensorProto,
//! ValueInfoProto, metadata entries). Opset 17 of the default domain, IR version 8, standard
//! operators only (Conv, Relu, Sigmoid).

use crate::net::{Layer, LayerParams};

/// Protobuf field writer.
#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u32, wire: u8) {
        self.varint((u64::from(field) << 3) | u64::from(wire));
    }
    fn int(&mut self, field: u32, v: i64) -> &mut Self {
        self.key(field, 0);
        self.varint(v as u64);
        self
    }
    fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(&mut self, field: u32, m: &Msg) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

const FLOAT: i64 = 1;
const ATTR_INTS: i64 = 7;

fn attr_ints(name: &str, values: &[i64]) -> Msg {
    let mut a = Msg::default();
    a.str(1, name);
    for v in values {
        a.int(8, *v);
    }
    a.int(20, ATTR_INTS);
    a
}

fn tensor(name: &str, dims: &[usize], values: &[f32]) -> Msg {
    let mut t = Msg::default();
    for d in dims {
        t.int(1, *d as i64);
    }
    t.int(2, FLOAT);
    t.str(8, name);
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}

/// A float tensor value: `dims` of Some(size) or None for a named symbolic axis.
fn value_info(name: &str, dims: &[Result<usize, &str>]) -> Msg {
    let mut shape = Msg::default();
    for d in dims {
        let mut dim = Msg::default();
        match d {
            Ok(n) => dim.int(1, *n as i64),
            Err(p) => dim.str(2, p),
        };
        shape.msg(1, &dim);
    }
    let mut tt = Msg::default();
    tt.int(1, FLOAT).msg(2, &shape);
    let mut ty = Msg::default();
    ty.msg(1, &tt);
    let mut v = Msg::default();
    v.str(1, name).msg(2, &ty);
    v
}

fn node(op: &str, name: &str, inputs: &[&str], outputs: &[&str], attrs: &[Msg]) -> Msg {
    let mut n = Msg::default();
    for i in inputs {
        n.str(1, i);
    }
    for o in outputs {
        n.str(2, o);
    }
    n.str(3, name).str(4, op);
    for a in attrs {
        n.msg(5, a);
    }
    n
}

/// What goes into the model file.
pub(crate) struct Graph<'a> {
    pub name: &'a str,
    pub input: &'a str,
    pub output: &'a str,
    /// Input size (square), channels 3.
    pub size: usize,
    pub layers: &'a [Layer],
    /// Per layer: (weight shape, weights, biases).
    pub params: &'a [LayerParams],
    pub metadata: &'a [(&'a str, String)],
    pub doc: &'a str,
}

/// The serialised ModelProto: the layers as Conv (+ Relu), the head through Sigmoid.
pub(crate) fn model(g: &Graph) -> Vec<u8> {
    let mut graph = Msg::default();
    let mut current = g.input.to_string();
    let mut size = g.size;
    for (i, (l, (shape, w, b))) in g.layers.iter().zip(g.params).enumerate() {
        let (wn, bn, out) = (
            format!("conv{i}.weight"),
            format!("conv{i}.bias"),
            format!("conv{i}"),
        );
        let p = l.padding() as i64;
        let k = l.kernel as i64;
        let attrs = [
            attr_ints("kernel_shape", &[k, k]),
            attr_ints("pads", &[p, p, p, p]),
            attr_ints("strides", &[l.stride as i64, l.stride as i64]),
            attr_ints("dilations", &[l.dilation as i64, l.dilation as i64]),
        ];
        graph.msg(
            1,
            &node("Conv", &out, &[&current, &wn, &bn], &[&out], &attrs),
        );
        current = out;
        if l.relu {
            let r = format!("relu{i}");
            graph.msg(1, &node("Relu", &r, &[&current], &[&r], &[]));
            current = r;
        }
        graph.msg(5, &tensor(&wn, shape, w));
        graph.msg(5, &tensor(&bn, &[b.len()], b));
        size = (size + 2 * l.padding() - l.dilation * (l.kernel - 1) - 1) / l.stride + 1;
    }
    graph.msg(
        1,
        &node("Sigmoid", "sigmoid", &[&current], &[g.output], &[]),
    );
    graph.str(2, g.name);
    graph.msg(
        11,
        &value_info(g.input, &[Err("N"), Ok(3), Ok(g.size), Ok(g.size)]),
    );
    graph.msg(
        12,
        &value_info(g.output, &[Err("N"), Ok(1), Ok(size), Ok(size)]),
    );
    let mut m = Msg::default();
    m.int(1, 8);
    m.str(2, "tracekit");
    m.str(3, env!("CARGO_PKG_VERSION"));
    m.str(6, g.doc);
    m.msg(7, &graph);
    let mut opset = Msg::default();
    opset.str(1, "").int(2, 17);
    m.msg(8, &opset);
    for (k, v) in g.metadata {
        let mut e = Msg::default();
        e.str(1, k).str(2, v);
        m.msg(14, &e);
    }
    m.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_are_little_endian_base_128() {
        let mut m = Msg::default();
        m.varint(1);
        m.varint(300);
        m.varint(u64::MAX);
        assert_eq!(&m.0[..3], &[1, 0xAC, 0x02]);
        assert_eq!(m.0.len(), 3 + 10);
    }
}
