// Everything a model needs from ops/: one include for the DSL.
#pragma once

#include "graph/scope.h"
#include "ops/activation.h"
#include "ops/attention.h"
#include "ops/autodiff_ops.h"
#include "ops/binary.h"
#include "ops/broadcast.h"
#include "ops/conv1d.h"
#include "ops/dropout.h"
#include "ops/embedding.h"
#include "ops/group_norm.h"
#include "ops/layer_norm.h"
#include "ops/loss.h"
#include "ops/matmul.h"
#include "ops/mish.h"
#include "ops/shape_ops.h"
#include "ops/softmax.h"
