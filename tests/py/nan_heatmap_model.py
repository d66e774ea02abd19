import sys, numpy as np, onnx
from onnx import helper, numpy_helper, TensorProto
two = numpy_helper.from_array(np.array(2.0, dtype=np.float32), "two")
g = helper.make_graph(
    [helper.make_node("Sub", ["image", "two"], ["d"]), helper.make_node("Sqrt", ["d"], ["heatmap"])],
    "nan", [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, "H", "W"])],
    [helper.make_tensor_value_info("heatmap", TensorProto.FLOAT, ["N", 3, "H", "W"])], [two])
onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)], ir_version=8), sys.argv[1])
