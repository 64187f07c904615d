// camd's behavioural simple-dual-port block RAM, the body of its models of Elphel's Xilinx
// wrappers (`ram18_var_w_var_r.v`, `ram_var_w_var_r.v`): BITS bits, write and read widths
// 1 << LOG2WIDTH_* bits (the parity bits are not modelled), write byte enables per 8 data bits,
// read data latched on `ren`, and with REGISTERS = 1 a second (output) register loaded on
// `regen`, as the primitives' DO_REG = 1.
`timescale 1ns/1ps
module camd_bram #(
    parameter integer BITS = 16384,
    parameter integer ADDR_BITS = 14,
    parameter integer WEB_WIDTH = 4,
    parameter integer REGISTERS = 0,
    parameter integer LOG2WIDTH_WR = 5,
    parameter integer LOG2WIDTH_RD = 5
) (
    input                                      rclk,
    input  [ADDR_BITS-1-LOG2WIDTH_RD:0]        raddr,
    input                                      ren,
    input                                      regen,
    output [(1 << LOG2WIDTH_RD)-1:0]           data_out,
    input                                      wclk,
    input  [ADDR_BITS-1-LOG2WIDTH_WR:0]        waddr,
    input                                      we,
    input  [WEB_WIDTH-1:0]                     web,
    input  [(1 << LOG2WIDTH_WR)-1:0]           data_in
);
    localparam WW = 1 << LOG2WIDTH_WR;
    localparam RW = 1 << LOG2WIDTH_RD;
    reg            bits [0:BITS-1];
    reg   [RW-1:0] latch = 0;
    reg   [RW-1:0] out_reg = 0;
    integer        i;
    assign data_out = REGISTERS ? out_reg : latch;
    always @(posedge wclk)
        if (we)
            for (i = 0; i < WW; i = i + 1)
                if (web[(WW >= 8) ? (i / 8) : 0])
                    bits[waddr * WW + i] <= data_in[i];
    always @(posedge rclk) begin
        if (ren)
            for (i = 0; i < RW; i = i + 1)
                latch[i] <= bits[raddr * RW + i];
        if (regen)
            out_reg <= latch;
    end
endmodule
