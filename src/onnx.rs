//! The part of the ONNX file format that `export` writes: the protobuf messages of
//! `onnx.proto` it needs (field numbers as there), and a graph builder. No runtime: the
//! graphs are checked by `export::check_onnx`'s reading of the ONNX operator spec, and by
//! onnxruntime in `benches/deploy_onnx.py`.
use prost::Message;

/// ONNX's `TensorProto.DataType` values used here.
pub mod dtype {
    /// float32.
    pub const FLOAT: i32 = 1;
    /// int64.
    pub const INT64: i32 = 7;
    /// float64.
    pub const DOUBLE: i32 = 11;
}

/// `AttributeProto.AttributeType` values used here.
mod attr_type {
    pub const FLOAT: i32 = 1;
    pub const INT: i32 = 2;
    pub const INTS: i32 = 7;
}

/// The IR version written (onnxruntime 1.16 and later read it).
pub const IR_VERSION: i64 = 8;
/// The operator set the graphs use.
pub const OPSET: i64 = 17;

/// `ModelProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    /// The IR version.
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    /// The producing tool.
    #[prost(string, tag = "2")]
    pub producer_name: String,
    /// Its version.
    #[prost(string, tag = "3")]
    pub producer_version: String,
    /// A description.
    #[prost(string, tag = "6")]
    pub doc_string: String,
    /// The graph.
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    /// The operator sets the graph uses.
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    /// Free-form key/value metadata.
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

/// `OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    /// The domain ("" is the default ONNX operator set).
    #[prost(string, tag = "1")]
    pub domain: String,
    /// Its version.
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `StringStringEntryProto`.
#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntryProto {
    /// Key.
    #[prost(string, tag = "1")]
    pub key: String,
    /// Value.
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `GraphProto`.
#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    /// The nodes, in topological order.
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    /// The graph's name.
    #[prost(string, tag = "2")]
    pub name: String,
    /// The constant tensors (weights).
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    /// Inputs.
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    /// Outputs.
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `NodeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    /// Input value names ("" for an omitted optional input).
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    /// Output value names.
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    /// The node's name.
    #[prost(string, tag = "3")]
    pub name: String,
    /// The operator.
    #[prost(string, tag = "4")]
    pub op_type: String,
    /// Its attributes.
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

/// `AttributeProto` (float, int and ints attributes).
#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// A float value.
    #[prost(float, tag = "2")]
    pub f: f32,
    /// An int value.
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// A list of ints.
    #[prost(int64, repeated, tag = "8")]
    pub ints: Vec<i64>,
    /// Which of the values is set (`AttributeProto.AttributeType`).
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

/// `TensorProto`, with its data as little-endian `raw_data`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    /// Shape.
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    /// Element type ([`dtype`]).
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    /// Name.
    #[prost(string, tag = "8")]
    pub name: String,
    /// The elements, little-endian.
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
}

/// `ValueInfoProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Type.
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

/// `TypeProto` (tensor types only).
#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    /// A tensor type.
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

/// `TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    /// Element type ([`dtype`]).
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    /// Shape.
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    /// The dimensions.
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

/// `TensorShapeProto.Dimension`: a size, or a named free size.
#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    /// A fixed size.
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    /// A named size (the batch).
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

/// An attribute value for [`Graph::node`].
#[derive(Debug, Clone, Copy)]
pub enum Attr<'a> {
    /// A float.
    Float(f32),
    /// An int.
    Int(i64),
    /// A list of ints.
    Ints(&'a [i64]),
}

/// Builds a graph node by node.
#[derive(Debug, Default)]
pub struct Graph {
    proto: GraphProto,
}

impl Graph {
    /// Declares an input or output `[batch, width]` of `elem_type`.
    fn value(name: &str, elem_type: i32, width: i64) -> ValueInfoProto {
        ValueInfoProto {
            name: name.into(),
            r#type: Some(TypeProto {
                tensor_type: Some(TensorTypeProto {
                    elem_type,
                    shape: Some(TensorShapeProto {
                        dim: vec![
                            Dimension {
                                dim_value: None,
                                dim_param: Some("batch".into()),
                            },
                            Dimension {
                                dim_value: Some(width),
                                dim_param: None,
                            },
                        ],
                    }),
                }),
            }),
        }
    }

    /// Adds a graph input `[batch, width]`.
    pub fn input(&mut self, name: &str, elem_type: i32, width: i64) {
        self.proto.input.push(Self::value(name, elem_type, width));
    }

    /// Adds a graph output `[batch, width]`.
    pub fn output(&mut self, name: &str, elem_type: i32, width: i64) {
        self.proto.output.push(Self::value(name, elem_type, width));
    }

    /// Adds a float32 constant.
    pub fn f32s(&mut self, name: &str, dims: &[i64], data: &[f32]) {
        let raw = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.constant(name, dims, dtype::FLOAT, raw);
    }

    /// Adds a float64 constant.
    pub fn f64s(&mut self, name: &str, dims: &[i64], data: &[f64]) {
        let raw = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.constant(name, dims, dtype::DOUBLE, raw);
    }

    /// Adds an int64 constant.
    pub fn i64s(&mut self, name: &str, dims: &[i64], data: &[i64]) {
        let raw = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        self.constant(name, dims, dtype::INT64, raw);
    }

    fn constant(&mut self, name: &str, dims: &[i64], data_type: i32, raw_data: Vec<u8>) {
        self.proto.initializer.push(TensorProto {
            dims: dims.to_vec(),
            data_type,
            name: name.into(),
            raw_data,
        });
    }

    /// Adds a node `op(inputs) -> outputs` with `attrs`.
    pub fn node(&mut self, op: &str, inputs: &[&str], outputs: &[&str], attrs: &[(&str, Attr)]) {
        let attribute = attrs
            .iter()
            .map(|&(name, a)| {
                let mut p = AttributeProto {
                    name: name.into(),
                    ..Default::default()
                };
                match a {
                    Attr::Float(f) => (p.f, p.r#type) = (f, attr_type::FLOAT),
                    Attr::Int(i) => (p.i, p.r#type) = (i, attr_type::INT),
                    Attr::Ints(v) => (p.ints, p.r#type) = (v.to_vec(), attr_type::INTS),
                }
                p
            })
            .collect();
        let n = self.proto.node.len();
        self.proto.node.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outputs.iter().map(|s| s.to_string()).collect(),
            name: format!("{op}_{n}"),
            op_type: op.into(),
            attribute,
        });
    }

    /// The model holding this graph, as file bytes; `metadata` goes into its
    /// `metadata_props`.
    pub fn into_model(mut self, name: &str, metadata: &[(&str, String)]) -> Vec<u8> {
        self.proto.name = name.into();
        ModelProto {
            ir_version: IR_VERSION,
            producer_name: "gruppo".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            doc_string: String::new(),
            graph: Some(self.proto),
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            metadata_props: metadata
                .iter()
                .map(|(k, v)| StringStringEntryProto {
                    key: k.to_string(),
                    value: v.clone(),
                })
                .collect(),
        }
        .encode_to_vec()
    }
}
